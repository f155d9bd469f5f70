"""``torch.compile`` of the SAC losses (``EQRLConfig.compile_update``): the same math as the eager update, with the
elementwise work fused and most of Python's per-op dispatch gone (``reports/train-bench.md``).

    auto: on for a CPU run of >= COMPILE_MIN_STEPS gradient steps under fast numerics, where the one-time compile
          (tens of seconds on a fresh machine, a few from inductor's on-disk cache) is earned back within the run
          for the full latent (``reports/train-bench.md``: break-even steps; the tiled latent's cold compile takes
          longer to earn back); off otherwise (and always under ``--numerics reproducible``: inductor's own kernels
          are not oneMKL's pinned branch)
    on:   always (any device)
    off:  never

Inductor runs with ``fallback_random``, so every random draw is torch's own generator, in the eager order, and the
networks take their compile forms (``for_compile``: the same values, other rounding) only inside a compiled call, so
acting, q_std at rollout time and a fallback stay the eager forms: a compiled update gives the eager numbers to float
tolerance (``tests/test_eqrl_agent.py``). Under ``auto`` a compile that fails (no C++ compiler, a backend error) leaves
the losses eager, with one warning, and the random state as it was before the attempt.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Sequence

import torch

from eqrl_offline import numerics

COMPILE_MIN_STEPS = 10_000


def wants_compile(mode: str, train_steps: int, device: torch.device | str) -> bool:
    """Whether a run compiles its SAC losses (the rule in the module docstring)."""
    if mode == "auto":
        return (torch.device(device).type == "cpu" and train_steps >= COMPILE_MIN_STEPS
                and numerics.current_mode() == "fast")
    return mode == "on"


def _forms(nets: Sequence[torch.nn.Module], on: bool) -> None:
    for net in nets:
        net.for_compile = on


def compiled(fn: Callable, strict: bool, nets: Sequence[torch.nn.Module] = ()) -> Callable:
    """``fn`` through ``torch.compile`` (static shapes, one graph, inductor with ``fallback_random``; its backward
    compiled with its forward, so a failure shows at the first call), with ``nets`` in their compile forms during each
    compiled call. ``strict`` False: if the first call fails, warn once, put the random state back and stay eager."""
    fast = torch.compile(fn, dynamic=False, fullgraph=True, options={"fallback_random": True})
    state = {"first": True, "fell_back": False}

    def run_fast(*args, **kwargs):
        _forms(nets, True)
        try:
            return fast(*args, **kwargs)
        finally:
            _forms(nets, False)

    def call(*args, **kwargs):
        if state["fell_back"]:
            return fn(*args, **kwargs)
        if not state["first"]:
            return run_fast(*args, **kwargs)
        import torch._functorch.config as functorch_config

        rng = torch.get_rng_state()
        try:
            with functorch_config.patch(force_non_lazy_backward_lowering=True):
                out = run_fast(*args, **kwargs)
        except Exception as e:  # noqa: BLE001 - any backend failure; re-raised when compile_update=on
            if strict:
                raise
            warnings.warn(f"torch.compile of {getattr(fn, '__name__', 'the loss')} failed ({type(e).__name__}); "
                          "the update stays eager (compile_update=off hides this)", RuntimeWarning, stacklevel=2)
            torch.set_rng_state(rng)
            state["fell_back"] = True
            out = fn(*args, **kwargs)
        state["first"] = False
        return out

    call.state = state  # first: not called yet; fell_back: the compile failed and ``fn`` runs eager
    return call
