"""The floating-point settings that decide whether a run's numbers repeat on another machine.

Training is chaotic: one rounding that differs in one matrix product moves every later step, and a single-seed result
with it. What differs between two x86 machines here is the GEMM kernel oneMKL picks for the CPU (AVX2 or AVX-512).
Measured on this project's AVX-512 Xeon, 200 SAC steps of ``eqrl train-offline``:
- the default branch and ``MKL_CBWR=AVX2`` give other weights;
- ATen's own kernel level (``ATEN_CPU_CAPABILITY=avx2``) and 1 against 2 threads give the same.

The package therefore pins oneMKL to its AVX2 branch (Conditional Numerical Reproducibility), unless the user has set
``MKL_CBWR``. oneMKL documents the same results on every Intel CPU with AVX2 at a fixed thread count. On other CPUs
it falls back to its default branch. Measured under qemu (``scripts/cross_cpu_check.py``): an emulated Intel Haswell
gives the pinned bits of this AVX-512 Xeon; an emulated AMD EPYC-Rome gives other bits, pinned or not. The pin must
precede the first matrix product, so it is made when the package is imported (``eqrl_offline/__init__.py``); worker
processes inherit it. A process that ran a matrix product before importing the package keeps the branch it had, while
:func:`numerics` reports the variable: import the package first, or export ``MKL_CBWR`` yourself. Every adaptor's
``config.json`` and every eval log records :func:`numerics`, so a figure that does not repeat can be traced to its
settings, and ``--resume`` refuses another branch.
"""

from __future__ import annotations

import os

MKL_BRANCH = "AVX2"


def pin() -> None:
    """MKL_CBWR = AVX2 unless already set (the user's choice wins, e.g. ``MKL_CBWR=AUTO`` for the fastest kernels)."""
    os.environ.setdefault("MKL_CBWR", MKL_BRANCH)


def numerics() -> dict:
    """What an artifact records: oneMKL's branch, ATen's CPU kernel level, torch's threads and version."""
    import torch

    return {"mkl_cbwr": os.environ.get("MKL_CBWR", "AUTO"), "cpu_capability": torch.backends.cpu.get_cpu_capability(),
            "torch_threads": torch.get_num_threads(), "torch": torch.__version__}
