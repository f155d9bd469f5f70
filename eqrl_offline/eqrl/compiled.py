"""``torch.compile`` of the SAC losses (``EQRLConfig.compile_update``): the same math as the eager update, with the
elementwise work fused and most of Python's per-op dispatch gone (``reports/train-bench.md``).

    auto: on for a CPU run of >= COMPILE_MIN_STEPS gradient steps under fast numerics, where the one-time compile
          (seconds, cached on disk by inductor) is a small share of the run; off otherwise (and always under
          ``--numerics reproducible``: inductor's own kernels are not oneMKL's pinned branch)
    on:   always (any device)
    off:  never

Inductor runs with ``fallback_random``, so every random draw is torch's own generator, in the eager order: a compiled
update gives the eager update's numbers to float tolerance (``tests/test_eqrl_agent.py``). Under ``auto`` a compile
that fails (no C++ compiler, a backend error) leaves the losses eager, with one warning.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable

import torch

from eqrl_offline import numerics

COMPILE_MIN_STEPS = 10_000
MODES = ("auto", "on", "off")


def wants_compile(mode: str, train_steps: int, device: torch.device | str) -> bool:
    """Whether a run compiles its SAC losses (the rule in the module docstring)."""
    if mode == "auto":
        return (torch.device(device).type == "cpu" and train_steps >= COMPILE_MIN_STEPS
                and numerics.current_mode() == "fast")
    return mode == "on"


def compiled(fn: Callable, strict: bool) -> Callable:
    """``fn`` through ``torch.compile`` (static shapes, inductor with ``fallback_random``). ``strict`` False: if the
    first call fails to compile, warn once and stay eager (the failure comes before the graph runs, so no random draw
    is spent)."""
    fast = torch.compile(fn, dynamic=False, options={"fallback_random": True})
    state = {"fn": fast, "first": True, "fell_back": False}

    def call(*args, **kwargs):
        if not state["first"]:
            return state["fn"](*args, **kwargs)
        try:
            out = fast(*args, **kwargs)
        except Exception as e:  # noqa: BLE001 - any backend failure; re-raised when compile_update=on
            if strict:
                raise
            warnings.warn(f"torch.compile of {getattr(fn, '__name__', 'the loss')} failed ({type(e).__name__}); "
                          "the update stays eager (compile_update=off hides this)", RuntimeWarning, stacklevel=2)
            state["fn"], state["fell_back"] = fn, True
            out = fn(*args, **kwargs)
        state["first"] = False
        return out

    call.state = state  # state["fell_back"]: the compile failed and ``fn`` runs eager
    return call
