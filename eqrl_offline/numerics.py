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

So importing the package pins oneMKL to its COMPATIBLE branch (Conditional Numerical Reproducibility), unless the
user has set ``MKL_CBWR`` (``AUTO`` gives the CPU's fastest kernels back; ``reports/numerics-bench.md`` has the
price). train-offline and the eval workers run 1 torch thread. Under the pin, a shortened ``train-offline`` then
``eval --sim`` gave the same adaptor and the same actions, bit for bit, on all three CPUs (``--workload pipeline``,
``reports/cross-cpu-pipeline.md``). The pin must precede the first matrix product, so it is made when the package is
imported (``eqrl_offline/__init__.py``); worker processes inherit it. A process that ran a matrix product before
importing the package keeps the branch it had, while :func:`numerics` reports the variable: import the package first,
or export ``MKL_CBWR`` yourself. Every adaptor's ``config.json`` and every eval log records :func:`numerics`, so a
figure that does not repeat can be traced to its settings, and ``--resume`` refuses another branch.
"""

from __future__ import annotations

import os

MKL_BRANCH = "COMPATIBLE"


def pin() -> None:
    """MKL_CBWR = COMPATIBLE unless already set (the user's choice wins, e.g. ``MKL_CBWR=AUTO`` for the fastest
    kernels)."""
    os.environ.setdefault("MKL_CBWR", MKL_BRANCH)


def numerics() -> dict:
    """What an artifact records: oneMKL's branch, ATen's CPU kernel level, oneDNN's ISA cap, torch's threads and
    version."""
    import torch

    return {"mkl_cbwr": os.environ.get("MKL_CBWR", "AUTO"), "cpu_capability": torch.backends.cpu.get_cpu_capability(),
            "onednn_max_cpu_isa": os.environ.get("ONEDNN_MAX_CPU_ISA", "ALL"), "torch_threads": torch.get_num_threads(),
            "torch": torch.__version__}


def host_cpu() -> str:
    """The CPU's model name (Linux ``/proc/cpuinfo``; ``?`` elsewhere), which a cross-machine report names."""
    try:
        with open("/proc/cpuinfo") as f:
            return next((ln.split(":", 1)[1].strip() for ln in f if ln.startswith("model name")), "?")
    except OSError:
        return "?"
