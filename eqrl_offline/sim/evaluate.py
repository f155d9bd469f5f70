"""``eqrl eval --sim``: closed-loop evaluation of methods (fixed cells, adaptors) on held-out seeds.

Metrics per method (paper §4): success with a 95 % Wilson interval, mean episode length, amortized NFE
ΣK/ΣC per episode (the paper's Rel. NFE), mean K and C, inference wall time per episode, and modeled
episode time = steps / control rate + Σ query latency (synchronous execution, as on a robot), where the
query latency is the sampler's measured batch-1 latency at that K.
"""

from __future__ import annotations

import math
import multiprocessing as mp
import queue as queue_mod
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from eqrl_offline.errors import EqrlError
from eqrl_offline.sim.metaworld_env import CONTROL_HZ, EVAL_SEED_BASE, make_metaworld, reset_seeded
from eqrl_offline.sim.rollout import EpisodeResult, FixedSchedule, run_episodes

FIXED_GRID_K = (1, 2, 3, 5, 10, 15)
FIXED_GRID_C = (5, 10, 20, 40)


@dataclass
class MethodSpec:
    """A method to evaluate: a fixed cell (K, C, latent) or an adaptor checkpoint."""

    name: str
    K: int = 10
    C: int = 20
    latent: str = "gaussian"
    adaptor: str | None = None


def parse_method(text: str, base_k: int = 10, base_c: int = 20) -> MethodSpec:
    """``base``, ``base-zero``, ``fixed:K,C`` or ``NAME=ADAPTOR_DIR``."""
    if text == "base":
        return MethodSpec("base", base_k, base_c)
    if text == "base-zero":
        return MethodSpec("base-zero", base_k, base_c, latent="zero")
    if text.startswith("fixed:"):
        try:
            k, c = (int(v) for v in text[len("fixed:"):].split(","))
        except ValueError:
            raise EqrlError("--method", f"{text!r} is not of the form fixed:K,C (e.g. fixed:10,20)") from None
        if k < 1 or c < 1:
            raise EqrlError("--method", f"{text!r}: K and C must be >= 1")
        return MethodSpec(f"fixed:{k},{c}", k, c)
    if "=" in text:
        name, path = text.split("=", 1)
        if not Path(path).is_dir():
            raise EqrlError(path, f"adaptor folder for method {name!r} does not exist")
        return MethodSpec(name, adaptor=path)
    raise EqrlError("--method", f"{text!r} is not base, base-zero, fixed:K,C or NAME=ADAPTOR_DIR")


def fixed_grid_methods(ks=FIXED_GRID_K, cs=FIXED_GRID_C) -> list[MethodSpec]:
    return [MethodSpec(f"fixed:{k},{c}", k, c) for k in ks for c in cs]


def wilson_interval(successes: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """95 % Wilson score interval for a binomial proportion; it always holds successes / n (no rounding past it)."""
    if n == 0:
        return (0.0, 1.0)
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return (max(0.0, min(p, centre - half)), min(1.0, max(p, centre + half)))


def calibrate_latency(sampler, ks=(1, 15), repeats: int = 20) -> tuple[float, float]:
    """Fit batch-1 query latency ≈ a + b·K (seconds) from timed samples at the given K."""
    obs = np.zeros((1, sampler.obs_dim), dtype=np.float32)
    w = sampler.zero_latent(1)
    times = []
    for k in ks:
        sampler.sample(obs, w, k)  # warm-up
        t0 = time.perf_counter()
        for _ in range(repeats):
            sampler.sample(obs, w, k)
        times.append((time.perf_counter() - t0) / repeats)
    b = (times[1] - times[0]) / (ks[1] - ks[0])
    a = times[0] - b * ks[0]
    return max(a, 0.0), max(b, 1e-9)


def summarize(results: list[EpisodeResult], fps: float, dsrl: dict | None = None) -> dict:
    """Per-method metrics from episode results."""
    n = len(results)
    succ = sum(r.success for r in results)
    rel = [r.sum_k / r.sum_c for r in results if r.sum_c > 0]
    ks = [q["K"] for r in results for q in r.queries]
    cs = [q["C"] for r in results for q in r.queries]
    infer = [sum(q["latency_s"] for q in r.queries) for r in results]
    modeled = [r.length / fps + t for r, t in zip(results, infer, strict=True)]
    out = {
        "episodes": n,
        "success": succ / max(n, 1),
        "ci": list(wilson_interval(succ, n)),
        "mean_length": float(np.mean([r.length for r in results])) if n else 0.0,
        "rel_nfe": float(np.mean(rel)) if rel else 0.0,
        "mean_K": float(np.mean(ks)) if ks else 0.0,
        "mean_C": float(np.mean(cs)) if cs else 0.0,
        "inference_s": float(np.mean(infer)) if n else 0.0,
        "time_s": float(np.mean(modeled)) if n else 0.0,
        "failures": {r.episode: r.failure for r in results if r.failure},
    }
    if dsrl:
        out["d_success"] = out["success"] - dsrl["success"]
        out["d_rel_nfe_pct"] = 100.0 * (out["rel_nfe"] - dsrl["rel_nfe"]) / dsrl["rel_nfe"] if dsrl["rel_nfe"] else 0.0
        out["d_time_pct"] = 100.0 * (out["time_s"] - dsrl["time_s"]) / dsrl["time_s"] if dsrl["time_s"] else 0.0
    return out


@dataclass
class EvalJob:
    """What one worker process runs: methods x its share of episodes."""

    task: str
    sampler_dir: str
    methods: list[MethodSpec]
    episodes: list[tuple[int, int]]
    max_steps: int = 500
    batch_envs: int = 25
    latent_seed: int = 0
    device: str = "cpu"
    log_steps: bool = True
    latency: tuple[float, float] = (0.0, 0.0)
    torch_threads: int = 1
    sim: str = "metaworld"


def build_scheduler(spec: MethodSpec, sampler):
    if spec.adaptor is None:
        return FixedSchedule(spec.K, spec.C, spec.latent, sampler=sampler, name=spec.name)
    from eqrl_offline.eqrl.policy_io import load_adaptor_scheduler

    return load_adaptor_scheduler(spec.adaptor, sampler, name=spec.name)


def env_factory(sim: str, task: str) -> tuple[Callable, Callable]:
    """(make_env, reset(env, seed)) for a simulator kind."""
    if sim == "aloha":
        from eqrl_offline.sim.aloha_env import make_aloha, reset_aloha

        return (lambda: make_aloha(task)), reset_aloha
    return (lambda: make_metaworld(task)), reset_seeded


def run_job(job: EvalJob, on_done: Callable[[str, EpisodeResult], None] | None = None) -> dict[str, list[EpisodeResult]]:
    import torch

    from eqrl_offline.sampler import load_sampler

    torch.set_num_threads(job.torch_threads)
    sampler = load_sampler(job.sampler_dir, device=job.device)
    a, b = job.latency
    out: dict[str, list[EpisodeResult]] = {}
    make_env, reset = env_factory(job.sim, job.task)
    for spec in job.methods:
        sched = build_scheduler(spec, sampler)
        out[spec.name] = run_episodes(
            make_env, reset, sampler, sched, job.episodes, job.max_steps,
            latent_seed=job.latent_seed, batch_envs=job.batch_envs, log_steps=job.log_steps,
            on_done=(lambda r, n=spec.name: on_done(n, r)) if on_done else None,
            latency_model=lambda k: a + b * k,
        )
    return out


def _worker(job: EvalJob, queue) -> None:
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles Ctrl-C and ends the workers

    def on_done(name, r):
        queue.put(("done", name, r))

    try:
        run_job(job, on_done)
        queue.put(("end", None, None))
    except BaseException as e:  # noqa: BLE001 - report to the parent, which decides
        queue.put(("error", None, f"{type(e).__name__}: {e}"))


def wave_shares(episodes: list[tuple[int, int]], batch_envs: int, workers: int) -> list[list[tuple[int, int]]]:
    """Split episodes into waves of ``batch_envs`` (one batched rollout each) and deal whole waves round-robin.

    A wave's results depend on the wave alone, so any number of workers (or Ray tasks) gives the same numbers."""
    waves = [episodes[i:i + batch_envs] for i in range(0, len(episodes), batch_envs)]
    return [[ep for w in waves[i::workers] for ep in w] for i in range(workers)]


def eval_seeds(episodes: int, seed: int = 0) -> list[tuple[int, int]]:
    """Held-out evaluation seeds: episode i of eval seed s uses env seed EVAL_SEED_BASE + 10_000·s + i."""
    return [(i, EVAL_SEED_BASE + 10_000 * seed + i) for i in range(episodes)]


def evaluate(task: str, sampler_dir: str, methods: list[MethodSpec], episodes: list[tuple[int, int]],
             workers: int = 1, device: str = "cpu", max_steps: int = 500, batch_envs: int = 25,
             latent_seed: int = 0, log_steps: bool = True, sim: str = "metaworld", engine: str = "local",
             address: str | None = None, on_done: Callable[[str, EpisodeResult], None] | None = None) -> tuple[dict[str, list[EpisodeResult]], dict]:
    """Run every method on every episode, split over ``workers`` processes.

    On Ctrl-C the episodes finished so far are returned with ``info["interrupted"] = True``.
    """
    from eqrl_offline.sampler import load_sampler

    sampler = load_sampler(sampler_dir, device=device)
    import torch

    torch.set_num_threads(1)
    latency = calibrate_latency(sampler)
    info = {"latency_s_intercept": latency[0], "latency_s_per_nfe": latency[1], "interrupted": False,
            "sampler_id": sampler.sampler_id, "control_hz": CONTROL_HZ}
    shares = wave_shares(episodes, batch_envs, workers)
    jobs = [EvalJob(task, str(sampler_dir), methods, share, max_steps, batch_envs, latent_seed, device, log_steps, latency,
                    sim=sim) for share in shares if share]
    results: dict[str, list[EpisodeResult]] = {m.name: [] for m in methods}

    def collect(name, r):
        results[name].append(r)
        if on_done:
            on_done(name, r)

    if engine == "ray":
        from eqrl_offline.scale.ray_engine import eval_ray

        kw = {"task": task, "sampler_dir": str(sampler_dir), "methods": methods, "max_steps": max_steps,
              "latent_seed": latent_seed, "device": device, "log_steps": log_steps, "latency": latency, "sim": sim}
        for name, res in eval_ray(kw, episodes, batch_envs, address=address, workers=workers).items():
            for r in res:
                collect(name, r)
    elif len(jobs) == 1:
        try:
            run_job(jobs[0], collect)
        except KeyboardInterrupt:
            info["interrupted"] = True
    else:
        ctx = mp.get_context("spawn")
        queue = ctx.Queue()
        procs = [ctx.Process(target=_worker, args=(j, queue), daemon=True) for j in jobs]
        for p in procs:
            p.start()
        ended = 0
        try:
            while ended < len(procs):
                try:
                    kind, name, payload = queue.get(timeout=1.0)
                except queue_mod.Empty:
                    dead = [p for p in procs if p.exitcode not in (None, 0)]
                    if dead:
                        raise EqrlError("--workers", f"an eval worker died with exit code {dead[0].exitcode}") from None
                    continue
                if kind == "done":
                    collect(name, payload)
                elif kind == "end":
                    ended += 1
                else:
                    raise EqrlError("eval worker", payload)
        except KeyboardInterrupt:
            info["interrupted"] = True
        finally:
            for p in procs:
                p.terminate()
                p.join(timeout=5)
    for name in results:
        results[name].sort(key=lambda r: r.episode)
    return results, info
