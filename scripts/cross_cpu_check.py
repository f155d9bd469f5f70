"""Do the numbers repeat on another CPU? The same train-offline run here and under emulated CPUs, weights compared.

    python scripts/cross_cpu_check.py --store STORE --cpu Haswell-v4 --cpu EPYC-Rome --out reports/cross-cpu.json
    python scripts/cross_cpu_check.py --workload gemm --steps 20 --cpu Haswell-v4 --cpu EPYC-Rome --out ...

``--workload gemm`` runs only the kind of work that diverged (the matrix products of an MLP's Adam steps), which takes
minutes under emulation where a train-offline run takes hours.

Each run is ``eqrl train-offline STORE --sampler models/peg-insert-side-v3-base --preset metaworld --steps N --seed 0``
(the demo's EQRL, shortened), once natively and once per ``--cpu`` under ``qemu-x86_64 -cpu MODEL`` (Debian's
qemu-user). The emulated CPU is what every library sees: its cpuid (vendor, AVX2, no AVX-512) picks oneMKL's,
ATen's and NumPy's kernels as that CPU would; qemu's floating point is IEEE, so a kernel gives the bits the real CPU
gives. The run is slow under emulation (tens of times), so N is small, but one rounding that differs in one matrix
product changes every later weight. The report gives each run's sha256 of ``adaptor.safetensors``, its recorded
``numerics``, the kernels NumPy found, and whether it equals the native run. ``--env K=V`` runs every leg with that
variable set (e.g. ``MKL_CBWR=AUTO``, to see the difference the pin removes).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PROBE = ("import json, numpy, torch; from numpy._core._multiarray_umath import __cpu_features__ as f; "
         "print(json.dumps({'numpy_simd': sorted(k for k in ('AVX2', 'FMA3', 'AVX512F', 'AVX512_SKX') if f.get(k)), "
         "'cpu_capability': torch.backends.cpu.get_cpu_capability()}))")


GEMM = """import hashlib, sys, torch
import eqrl_offline  # noqa: F401 - pins MKL_CBWR=AVX2 unless it is set
torch.manual_seed(0)
net = torch.nn.Sequential(torch.nn.Linear(64, 256), torch.nn.ReLU(), torch.nn.Linear(256, 256), torch.nn.ReLU(),
                          torch.nn.Linear(256, 1))
opt = torch.optim.Adam(net.parameters(), lr=1e-3)
x, y = torch.randn(256, 64), torch.randn(256, 1)
for _ in range(int(sys.argv[1])):
    loss = ((net(x) - y) ** 2).mean(); opt.zero_grad(); loss.backward(); opt.step()
print(hashlib.sha256(b"".join(p.detach().numpy().tobytes() for p in net.parameters())).hexdigest())
"""


def leg(cpu: str | None, store: str, steps: int, out: Path, env: dict, workload: str = "train") -> dict:
    # under qemu the interpreter is the real binary, its argv[0] the venv's (so the venv is found)
    python = sys.executable if cpu is None else os.path.realpath(sys.executable)
    pre = [] if cpu is None else ["qemu-x86_64", "-cpu", cpu, "-0", sys.executable]
    eqrl = str(Path(sys.executable).with_name("eqrl"))
    probe = subprocess.run([*pre, python, "-c", PROBE], capture_output=True, text=True, env=env, check=True)
    t0 = time.perf_counter()
    if workload == "gemm":  # the SAC networks' kind of work alone: an MLP's Adam steps, seconds natively
        out.parent.mkdir(parents=True, exist_ok=True)
        (out.parent / "gemm.py").write_text(GEMM)
        r = subprocess.run([*pre, python, str(out.parent / "gemm.py"), str(steps)], capture_output=True, text=True,
                           env=env, check=True)
        digest = r.stdout.strip().splitlines()[-1]
    else:
        subprocess.run([*pre, python, eqrl, "train-offline", store, "--sampler",
                        str(ROOT / "models/peg-insert-side-v3-base"), "--preset", "metaworld", "--steps", str(steps),
                        "--seed", "0", "--out", str(out)], capture_output=True, text=True, env=env, check=True)
        digest = hashlib.sha256((out / "adaptor.safetensors").read_bytes()).hexdigest()
    return {"cpu": cpu or "native", "seconds": round(time.perf_counter() - t0, 1), "sha256": digest,
            "numerics": {"mkl_cbwr": env.get("MKL_CBWR", "AVX2 (the package's pin)")},
            **json.loads(probe.stdout.strip().splitlines()[-1])}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--store", default=None, help="the demo's store (eqrl ingest datasets/peg-insert-side-v3)")
    ap.add_argument("--workload", choices=("train", "gemm"), default="train",
                    help="train: eqrl train-offline on --store; gemm: an MLP's Adam steps (minutes under emulation)")
    ap.add_argument("--cpu", action="append", default=[], help="a qemu CPU model (qemu-x86_64 -cpu help)")
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--env", action="append", default=[], help="K=V for every leg")
    ap.add_argument("--out", required=True)
    args = ap.parse_args()
    if args.workload == "train" and not args.store:
        ap.error("--workload train needs --store")
    if args.cpu and shutil.which("qemu-x86_64") is None:
        ap.error("--cpu needs qemu-x86_64 (Debian: apt-get install qemu-user)")
    env = dict(os.environ, HF_HUB_OFFLINE="1", **dict(kv.split("=", 1) for kv in args.env))
    tmp = Path(tempfile.mkdtemp(prefix="eqrl-xcpu-"))
    legs = [leg(None, args.store, args.steps, tmp / "native", env, args.workload)]
    for cpu in args.cpu:
        legs.append(leg(cpu, args.store, args.steps, tmp / cpu, env, args.workload))
        legs[-1]["same_as_native"] = legs[-1]["sha256"] == legs[0]["sha256"]
        print(json.dumps(legs[-1]), flush=True)
    host = next((ln.split(":", 1)[1].strip() for ln in open("/proc/cpuinfo") if ln.startswith("model name")), "?")
    doc = {"host_cpu": host, "workload": args.workload, "steps": args.steps, "env": args.env, "legs": legs}
    out = Path(args.out)
    out.write_text(json.dumps(doc, indent=2) + "\n")
    what = f"train-offline run ({args.steps} SAC steps, seed 0)" if args.workload == "train" else \
        f"MLP training ({args.steps} Adam steps of a 64-256-256-1 MLP on a 256 batch)"
    lines = [f"# The same {what} on other CPUs", "",
             f"`python scripts/cross_cpu_check.py {' '.join(sys.argv[1:])}`", "",
             f"Host: {host}. The other CPUs are emulated by `qemu-x86_64 -cpu MODEL` (qemu {qemu_version()}): every "
             "library picks its kernels from the emulated cpuid.", "",
             "| CPU | oneMKL branch | ATen kernels | NumPy SIMD | sha256 of the weights | same as native | wall s |",
             "|---|---|---|---|---|---|---|"]
    for g in legs:
        lines.append(f"| {g['cpu']} | {g['numerics']['mkl_cbwr']} | {g['cpu_capability']} | {', '.join(g['numpy_simd'])} "
                     f"| `{g['sha256'][:16]}` | {'—' if g['cpu'] == 'native' else ('yes' if g['same_as_native'] else 'no')} "
                     f"| {g['seconds']:.0f} |")
    out.with_suffix(".md").write_text("\n".join(lines) + "\n")
    shutil.rmtree(tmp, ignore_errors=True)


def qemu_version() -> str:
    try:
        return subprocess.run(["qemu-x86_64", "--version"], capture_output=True, text=True).stdout.split()[2]
    except (OSError, IndexError):
        return "?"


if __name__ == "__main__":
    main()
