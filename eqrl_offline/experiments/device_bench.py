"""The three hot loops on each device, side by side in one run (``scripts/gpu_bench.sh`` → ``reports/gpu-bench.md/.json``).

- **SAC updates/s** at the paper table's settings (the ``metaworld`` preset: M = 10 critics, batch 256, hidden 128,
  the full 200-d latent), the agent and its batches on the device;
- **scorer chunks/s**: the shipped reach-wall flow sampler generating chunks in batches of 256 at K = 10 (what
  ``eqrl score`` does for every state × draw × cell);
- **eval episodes/s**: closed-loop eval at (10, 20), 20 envs batched in one process, the sampler on the device (the
  simulator and the scheduler stay on the CPU); its time includes loading the sampler and building the envs, as a
  user's ``eqrl eval`` does.

Each rate is timed after a warm-up, with the device synchronized before the clock stops.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch

from eqrl_offline.fsutil import write_json_atomic, write_text_atomic

SAMPLER = Path("models/reach-wall-strict-v3-full")
TASK = "reach-wall-strict-v3"


def _sync(device: str) -> None:
    if device.startswith("cuda"):
        torch.cuda.synchronize(device)


def _rate(fn, device: str, seconds: float, warmup: int = 3) -> float:
    """Calls of ``fn`` per second, over at least ``seconds`` after ``warmup`` calls."""
    for _ in range(warmup):
        fn()
    _sync(device)
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        fn()
        n += 1
    _sync(device)
    return n / (time.perf_counter() - t0)


def sac_updates_per_s(device: str, seconds: float) -> float:
    from eqrl_offline.eqrl.agent import EQRLAgent
    from eqrl_offline.eqrl.config import build_config
    from eqrl_offline.eqrl.train import sac_update

    cfg = build_config("metaworld", overrides=["num_qs=10", "batch=256"])
    torch.manual_seed(0)
    agent = EQRLAgent(cfg, 39, 200, np.zeros(39), np.ones(39), device)
    g = torch.Generator().manual_seed(1)
    b = {"obs": torch.randn(256, 39, generator=g), "u": torch.rand(256, 202, generator=g) * 2 - 1,
         "reward": torch.randn(256, generator=g), "next_obs": torch.randn(256, 39, generator=g),
         "length": torch.full((256,), 20.0), "done": torch.zeros(256)}
    b = {k: v.to(device) for k, v in b.items()}
    return _rate(lambda: sac_update(agent, b), device, seconds)


def scorer_chunks_per_s(device: str, seconds: float, batch: int = 256, k: int = 10) -> float:
    from eqrl_offline.sampler import load_sampler

    smp = load_sampler(SAMPLER, device=device)
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(batch, smp.obs_dim)).astype(np.float32)
    w = smp.gaussian_latent(rng, batch)
    return batch * _rate(lambda: smp.sample(obs, w, k), device, seconds)


def eval_episodes_per_s(device: str, episodes: int) -> float:
    from eqrl_offline.sim.evaluate import EvalSpec, eval_seeds, evaluate_local
    from eqrl_offline.sim.methods import MethodSpec

    spec = EvalSpec(TASK, str(SAMPLER), [MethodSpec("fixed:10,20", 10, 20)], eval_seeds(episodes, seed=9),
                    workers=1, batch_envs=episodes, log_steps=False, device=device)
    t0 = time.perf_counter()
    evaluate_local(spec)
    return episodes / (time.perf_counter() - t0)


def device_name(device: str) -> str:
    if device.startswith("cuda"):
        return torch.cuda.get_device_name(device)
    from eqrl_offline.numerics import host_cpu

    return host_cpu()


def device_bench(devices: list[str], seconds: float = 10.0, episodes: int = 20) -> dict:
    torch.set_num_threads(max(1, torch.get_num_threads()))
    rows = {}
    for d in devices:
        rows[d] = {"name": device_name(d), "sac_updates_per_s": sac_updates_per_s(d, seconds),
                   "scorer_chunks_per_s": scorer_chunks_per_s(d, seconds), "eval_episodes_per_s": eval_episodes_per_s(d, episodes)}
    base = rows[devices[0]]
    for r in rows.values():
        r["vs_first"] = {k: r[k] / base[k] for k in ("sac_updates_per_s", "scorer_chunks_per_s", "eval_episodes_per_s")}
    return {"devices": rows, "seconds_per_rate": seconds, "eval_episodes": episodes, "torch": torch.__version__,
            "cpu_threads": torch.get_num_threads()}


def render(doc: dict) -> list[str]:
    first = next(iter(doc["devices"]))
    lines = ["# Device throughput", "", "The three hot loops on each device, measured in one run (`scripts/gpu_bench.sh`; "
             f"torch {doc['torch']}, {doc['cpu_threads']} CPU threads). Ratios are against `{first}`.", "",
             "| device | name | SAC updates/s | scorer chunks/s | eval episodes/s |", "|---|---|---|---|---|"]
    for d, r in doc["devices"].items():
        v = r["vs_first"]
        lines.append(f"| {d} | {r['name']} | {r['sac_updates_per_s']:.1f} ({v['sac_updates_per_s']:.2f}x) | "
                     f"{r['scorer_chunks_per_s']:.0f} ({v['scorer_chunks_per_s']:.2f}x) | "
                     f"{r['eval_episodes_per_s']:.2f} ({v['eval_episodes_per_s']:.2f}x) |")
    lines += ["", "SAC: the metaworld preset (M = 10, batch 256, hidden 128, 200-d latent). Scorer: batches of 256 chunks at "
              "K = 10 of the reach-wall flow sampler. Eval: reach-wall-strict at (10, 20), "
              f"{doc['eval_episodes']} envs batched in one process (the simulator on the CPU)."]
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--devices", default="cpu,cuda", help="comma-separated torch devices; the first is the baseline")
    ap.add_argument("--seconds", type=float, default=10.0, help="seconds each rate is timed for")
    ap.add_argument("--episodes", type=int, default=20, help="eval episodes per device")
    ap.add_argument("--report-dir", default="reports")
    ap.add_argument("--name", default="gpu-bench")
    a = ap.parse_args()
    devices = [d for d in a.devices.split(",") if d]
    missing = [d for d in devices if d.startswith("cuda") and not torch.cuda.is_available()]
    if missing:
        raise SystemExit(f"error: --devices: {', '.join(missing)}: this machine has no CUDA device")
    doc = device_bench(devices, a.seconds, a.episodes)
    out = Path(a.report_dir)
    out.mkdir(parents=True, exist_ok=True)
    write_json_atomic(out / f"{a.name}.json", doc)
    write_text_atomic(out / f"{a.name}.md", "\n".join(render(doc)) + "\n")
    print(f"{out / a.name}.md: " + "; ".join(f"{d}: {r['sac_updates_per_s']:.1f} updates/s, {r['scorer_chunks_per_s']:.0f} "
                                             f"chunks/s, {r['eval_episodes_per_s']:.2f} episodes/s"
                                             for d, r in doc["devices"].items()))


if __name__ == "__main__":
    main()
