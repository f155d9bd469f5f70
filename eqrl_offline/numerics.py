"""The floating-point settings that decide whether a run's numbers repeat on another machine.

Training is chaotic: one rounding that differs in one operation moves every later step, and a single-seed result
with it. Between two x86 CPUs, torch's CPU results differ where a library picks its kernel from the CPU. Measured
one operation at a time on this project's AVX-512 Xeon and on an Intel Haswell and an AMD EPYC-Rome emulated by qemu
(``scripts/cross_cpu_check.py --workload ops``, ``reports/cross-cpu-ops.md``):
- oneMKL's matrix products: its default branch and ``MKL_CBWR=AVX2`` agree on the two Intel CPUs, not on the AMD one
  (oneMKL ignores the AVX2 request there), and AVX2 changes with the thread count; ``MKL_CBWR=COMPATIBLE`` gives the
  same products on all three CPUs and at 1, 2 and 8 threads;
- oneMKL's vector math, which torch calls for sqrt, exp, log and tanh of float tensors: under COMPATIBLE the same on
  all three for exp, log and tanh, not for sqrt (nor is it correctly rounded). Torch's default Adam on the CPU takes
  its sqrt there, the fused Adam computes it exactly (IEEE), so every optimizer in the package is fused;
- the other kernels of the flow sampler and the SAC networks (SiLU, LayerNorm, sums): the same on all three. Softmax
  (ATen) and GELU (oneDNN) differ between AVX-512 and AVX2 CPUs unless ``ATEN_CPU_CAPABILITY=avx2`` and
  ``ONEDNN_MAX_CPU_ISA=AVX2`` are set, which the package does not do.

Two modes, chosen per run:
- ``fast`` (the default): the CPU's own kernels. Numbers repeat on this machine (seeded RNGs, 1 torch thread in
  train-offline and the eval workers), not necessarily on a CPU of another family.
- ``reproducible`` (``--numerics reproducible``, or ``EQRL_NUMERICS=reproducible`` in the environment): oneMKL pinned
  to its COMPATIBLE branch (Conditional Numerical Reproducibility). Under it, a shortened ``train-offline`` then
  ``eval --sim`` gave the same adaptor and the same actions, bit for bit, on all three CPUs (``--workload pipeline``,
  ``reports/cross-cpu-pipeline.md``), and the demo gave its committed figures on a real AMD EPYC. It costs speed
  (``reports/numerics-bench.md``).
An ``MKL_CBWR`` the user exported is left as it is in either mode, except that ``--numerics reproducible`` sets it.
The pin must precede the first matrix product: the environment variable is read when the package is imported, and
the CLI sets it before a verb does any work; worker processes inherit it. Every adaptor's ``config.json`` and every
eval log records :func:`numerics`, so a figure that does not repeat can be traced to its settings, and ``--resume``
refuses a run started under another branch.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator

MKL_BRANCH = "COMPATIBLE"
MODES = ("fast", "reproducible")
ENV = "EQRL_NUMERICS"


def mode_from_env() -> str:
    """The mode ``EQRL_NUMERICS`` asks for (``fast`` when unset); an unknown value is refused."""
    from eqrl_offline.errors import EqrlError

    mode = os.environ.get(ENV, "fast").strip().lower() or "fast"
    if mode not in MODES:
        raise EqrlError(ENV, f"{mode!r}; expected one of {', '.join(MODES)}")
    return mode


_PINNED_BY_US = False  # whether MKL_CBWR was set here (by the import or by apply), not by the user


def apply(mode: str, forced: bool = True) -> None:
    """``reproducible``: oneMKL's COMPATIBLE branch, for this process and the workers it starts (before the first
    matrix product). ``forced`` (``--numerics reproducible``) sets it over an ``MKL_CBWR`` the user exported; otherwise
    (the mode came from ``EQRL_NUMERICS``) the user's ``MKL_CBWR`` wins, as at import. ``fast``: a pin made here is
    undone; an ``MKL_CBWR`` the user exported stays."""
    global _PINNED_BY_US
    if mode not in MODES:
        from eqrl_offline.errors import EqrlError

        raise EqrlError("--numerics", f"{mode!r}; expected one of {', '.join(MODES)}")
    if mode == "reproducible":
        os.environ[ENV] = "reproducible"
        if forced or "MKL_CBWR" not in os.environ:
            _PINNED_BY_US = _PINNED_BY_US or os.environ.get("MKL_CBWR") is None or forced
            os.environ["MKL_CBWR"] = MKL_BRANCH
    else:
        os.environ.pop(ENV, None)
        if _PINNED_BY_US:
            os.environ.pop("MKL_CBWR", None)
            _PINNED_BY_US = False


def apply_from_env() -> None:
    """At import: pin oneMKL when ``EQRL_NUMERICS=reproducible`` (an ``MKL_CBWR`` the user set wins); otherwise leave
    the environment alone. An unknown value is left for the CLI to refuse."""
    global _PINNED_BY_US
    if os.environ.get(ENV, "").strip().lower() == "reproducible" and "MKL_CBWR" not in os.environ:
        os.environ["MKL_CBWR"] = MKL_BRANCH
        _PINNED_BY_US = True


@contextlib.contextmanager
def numerics_mode(flag: str | None) -> Iterator[None]:
    """The CLI's ``--numerics`` (or, without it, ``EQRL_NUMERICS``) for the block; the environment as it was after.
    (oneMKL reads its branch once, at its first call: in-process the block's mode holds only if nothing ran before.)"""
    global _PINNED_BY_US
    before = {k: os.environ.get(k) for k in (ENV, "MKL_CBWR")}
    pinned = _PINNED_BY_US
    apply(flag, forced=True) if flag is not None else apply(mode_from_env(), forced=False)
    try:
        yield
    finally:
        for k, v in before.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
        _PINNED_BY_US = pinned


def current_mode() -> str:
    """``reproducible`` when oneMKL runs its COMPATIBLE branch, else ``fast``."""
    return "reproducible" if os.environ.get("MKL_CBWR", "").upper().startswith(MKL_BRANCH) else "fast"


def numerics() -> dict:
    """What an artifact records: oneMKL's branch, ATen's CPU kernel level, oneDNN's ISA cap, torch's threads and
    version."""
    import torch

    return {"mode": current_mode(), "mkl_cbwr": os.environ.get("MKL_CBWR", "AUTO"), "cpu_capability": torch.backends.cpu.get_cpu_capability(),
            "onednn_max_cpu_isa": os.environ.get("ONEDNN_MAX_CPU_ISA", "ALL"), "torch_threads": torch.get_num_threads(),
            "torch": torch.__version__}


def host_cpu() -> str:
    """The CPU's model name (Linux ``/proc/cpuinfo``; ``?`` elsewhere), which a cross-machine report names."""
    try:
        with open("/proc/cpuinfo") as f:
            return next((ln.split(":", 1)[1].strip() for ln in f if ln.startswith("model name")), "?")
    except OSError:
        return "?"
