"""Benchmarks behind ``make bench``: every figure measured in one run, written to reports/*.md + .json.

    python -m eqrl_offline.experiments.bench aloha|lerobot|ingest|sampler|score|train|eval|scale|online [--quick]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from eqrl_offline.report.bench_report import NUMERICS_RATES as RATES
from eqrl_offline.report.bench_report import write_bench

DATASET = Path("datasets/peg-insert-side-v3")
BASE = Path("models/peg-insert-side-v3-base")


def _write(out_dir: Path, name: str, doc: dict) -> None:
    path = write_bench(out_dir, name, doc)
    print(f"{path}: " + ", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in doc.items()
                                  if not isinstance(v, dict | list)))


def bench_ingest(quick: bool, out_dir: Path) -> None:
    """Our columnar ingest against iterating the same dataset with LeRobotDataset.__getitem__."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from eqrl_offline.data import ingest

    runs = []
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(4):  # the first run pays one-time imports and a cold file cache: the median of the other three
            t0 = time.perf_counter()
            m = ingest(DATASET, Path(tmp) / f"store{i}")
            runs.append(time.perf_counter() - t0)
    first, ours = runs[0], float(np.median(runs[1:]))
    ds = LeRobotDataset("eqrl/peg-insert-side-v3", root=DATASET)
    n = min(len(ds), 1000 if quick else 4000)
    ds[0]
    t0 = time.perf_counter()
    for i in range(n):
        ds[i]
    theirs = (time.perf_counter() - t0) / n
    doc = {"frames": m["frames"], "frames_per_s": m["frames"] / ours, "lerobot_frames_per_s": 1.0 / theirs,
           "ratio": (m["frames"] / ours) * theirs, "lerobot_frames_timed": n, "first_run_frames_per_s": m["frames"] / first,
           "first_run_ratio": (m["frames"] / first) * theirs, "dataset": str(DATASET)}
    _write(out_dir, "ingest", doc)


def _nfe_rate(sampler, batch: int, k: int, seconds: float) -> float:
    obs = np.zeros((batch, sampler.obs_dim), np.float32)
    w = sampler.zero_latent(batch)
    inputs = sampler.input_spec.dummy(batch)
    sampler.sample(obs, w, k, inputs)
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        sampler.sample(obs, w, k, inputs)
        n += 1
    return n * batch * k / (time.perf_counter() - t0)


def bench_sampler(quick: bool, out_dir: Path) -> None:
    from eqrl_offline.sampler import load_sampler

    torch.set_num_threads(int(os.environ.get("EQRL_THREADS", "2")))
    s = load_sampler(BASE)
    rates = {b: _nfe_rate(s, b, 10, 1.0 if quick else 3.0) for b in (1, 64, 1024)}
    doc = {"sampler_id": s.sampler_id, "sampler": str(BASE), "threads": torch.get_num_threads(),
           "nfe_per_s": {str(b): r for b, r in rates.items()}, "ms_per_nfe_batch1": 1000 / rates[1]}
    _write(out_dir, "sampler", doc)


def bench_score(quick: bool, out_dir: Path) -> None:
    """Prefix sharing + batching against a naive loop that regenerates a chunk per (K, C) cell."""
    from eqrl_offline.data import Store, ingest
    from eqrl_offline.proxy.metrics import per_step_error
    from eqrl_offline.proxy.score import ScoreConfig, score
    from eqrl_offline.sampler import load_sampler

    torch.set_num_threads(int(os.environ.get("EQRL_THREADS", "2")))
    s = load_sampler(BASE)
    ks, cs = [1, 2, 3, 5, 10, 15], [5, 10, 20, 40]
    with tempfile.TemporaryDirectory() as tmp:
        ingest(DATASET, Path(tmp) / "store")
        st = Store(Path(tmp) / "store")
        cfg = ScoreConfig(ks=ks, cs=cs, seeds=4, stride=40 if quick else 20, batch=256)
        meta = score(st, s, Path(tmp) / "s.parquet", cfg)
        fast = meta["chunks_per_s"]
        rows = np.flatnonzero(st.frames["frame_index"].to_numpy() % cfg.stride == 0)[: 20 if quick else 40]
        std = st.stats("action")["std"].clip(1e-6)
        rng = np.random.default_rng(0)
        t0 = time.perf_counter()
        n = 0
        for r in rows:
            win = st.chunk_windows(np.array([r]), s.horizon)
            for k in ks:
                for c in cs:
                    pred = s.sample(st.states()[[r]], s.gaussian_latent(rng, 1), k, st.inputs(np.array([r]), s.input_spec))
                    per_step_error(pred[:, :c], win.actions[:, :c], std, np.arange(st.action_dim)).mean()
                n += 1
        naive = n / (time.perf_counter() - t0)  # chunks per (state, K), as counted for the fast path
    raw = _nfe_rate(s, 256, 10, 2.0)
    score_nfe_rate = meta["nfe"] / meta["seconds"]
    doc = {"chunks_per_s": fast, "naive_chunks_per_s": naive, "ratio": fast / naive,
           "raw_nfe_fraction": score_nfe_rate / raw, "raw_nfe_per_s_batch256": raw, "score_nfe_per_s": score_nfe_rate,
           "ks": ks, "cs": cs}
    _write(out_dir, "score-bench", doc)


def bench_train(quick: bool, out_dir: Path) -> None:
    """Gradient steps/s at batch 256 with M = 10: vectorized ensemble against a loop of 10 critics."""
    from eqrl_offline.eqrl.agent import EQRLAgent
    from eqrl_offline.eqrl.config import build_config
    from eqrl_offline.eqrl.networks import LoopCriticEnsemble
    from eqrl_offline.eqrl.train import sac_update

    torch.set_num_threads(int(os.environ.get("EQRL_THREADS", "2")))
    cfg = build_config("metaworld", overrides=["num_qs=10", "batch=256"])
    obs_dim, w_dim = 39, 200

    def batch():
        return {"obs": torch.randn(256, obs_dim), "u": torch.rand(256, w_dim + 2) * 2 - 1, "reward": torch.randn(256),
                "next_obs": torch.randn(256, obs_dim), "length": torch.full((256,), 20.0), "done": torch.zeros(256)}

    def rate(agent, steps):
        b = batch()
        sac_update(agent, b)
        t0 = time.perf_counter()
        for _ in range(steps):
            sac_update(agent, b)
        return steps / (time.perf_counter() - t0)

    steps = 20 if quick else 60
    vec = EQRLAgent(cfg, obs_dim, w_dim, np.zeros(obs_dim), np.ones(obs_dim))
    loop = EQRLAgent(cfg, obs_dim, w_dim, np.zeros(obs_dim), np.ones(obs_dim))
    import copy

    loop.critic = LoopCriticEnsemble(obs_dim, w_dim + 2, cfg.hidden, cfg.num_qs)
    loop.critic_targ = copy.deepcopy(loop.critic).requires_grad_(False)
    loop.opt_critic = torch.optim.Adam(loop.critic.parameters(), lr=cfg.lr_critic)
    v, lp = rate(vec, steps), rate(loop, steps)
    from eqrl_offline.experiments.train_bench import measure

    lat = {latent: measure(latent, quick) for latent in ("full", "tiled")}
    full = lat["full"]
    from eqrl_offline.eqrl.compiled import COMPILE_MIN_STEPS

    # a 500k-step run compiles its losses (compile_update=auto); fraction_of_bmm is that update's, beside the eager one's
    doc = {"steps_per_s": v, "loop_steps_per_s": lp, "ratio": v / lp,
           "projected_hours_500k": 500_000 / full["compiled_updates_per_s"] / 3600, "compile_min_steps": COMPILE_MIN_STEPS,
           "batch": 256, "num_qs": 10, "threads": torch.get_num_threads(), "w_dim": w_dim,
           "fraction_of_bmm": full["fraction_of_bmm_compiled"],
           **{k: full[k] for k in ("gflop_per_update", "update_gflop_per_s", "compiled_gflop_per_s", "bmm_gflop_per_s",
                                   "fraction_of_bmm_eager", "fraction_of_bmm_compiled", "fraction_of_bmm_compiled_range",
                                   "speedup_vs_reference",
                                   "speedup_range", "compiled_speedup", "compiled_speedup_range", "compile_s_cold",
                                   "compile_s_warm", "break_even_steps_cold", "break_even_steps_warm")}, "latents": lat}
    _write(out_dir, "train-bench", doc)


def bench_eval(quick: bool, out_dir: Path) -> None:
    """Episodes/s of closed-loop eval at 1 and 2 workers (sampler batched across envs in each)."""
    from eqrl_offline.sim.evaluate import EvalSpec, eval_seeds, evaluate_local
    from eqrl_offline.sim.methods import MethodSpec

    n = 10 if quick else 24
    eps = eval_seeds(n, seed=9)
    out = {}
    for w in (1, 2):
        t0 = time.perf_counter()
        evaluate_local(EvalSpec("peg-insert-side-v3", str(BASE), [MethodSpec("fixed:10,20", 10, 20)], eps, workers=w,
                                batch_envs=max(1, n // w), log_steps=False))
        out[w] = n / (time.perf_counter() - t0)
    doc = {"episodes": n, "episodes_per_s_1_worker": out[1], "episodes_per_s_2_workers": out[2], "speedup": out[2] / out[1]}
    _write(out_dir, "eval-bench", doc)


def bench_scale(quick: bool, out_dir: Path) -> None:
    """Score throughput: local engine vs Ray at 1 and 2 workers (same grid), and whether the tables match."""
    from eqrl_offline.data import Store, ingest
    from eqrl_offline.proxy.score import ScoreConfig, read_scores, score
    from eqrl_offline.sampler import load_sampler
    from eqrl_offline.scale.ray_engine import init_ray, score_ray

    torch.set_num_threads(1)
    s = load_sampler(BASE)
    cfg = ScoreConfig(ks=[1, 2, 3, 5, 10, 15], cs=[5, 10, 20, 40], seeds=4, stride=40 if quick else 10, batch=256)
    init_ray(None, num_cpus=2)
    with tempfile.TemporaryDirectory() as tmp:
        ingest(DATASET, Path(tmp) / "store")
        st = Store(Path(tmp) / "store")
        local = score(st, s, Path(tmp) / "local.parquet", cfg)
        r1 = score_ray(st, s, Path(tmp) / "r1.parquet", cfg, str(Path(tmp) / "store"), str(BASE), workers=1)
        r2 = score_ray(st, s, Path(tmp) / "r2.parquet", cfg, str(Path(tmp) / "store"), str(BASE), workers=2)
        keys = ["row", "K", "C", "seed"]
        same = read_scores(Path(tmp) / "local.parquet").sort(keys).equals(read_scores(Path(tmp) / "r2.parquet").sort(keys))
        runs = bench_runs(Path(tmp), quick)
    import ray

    ray.shutdown()
    doc = {"score": {"local_chunks_per_s": local["chunks_per_s"], "ray_1_chunks_per_s": r1["chunks_per_s"],
                     "ray_2_chunks_per_s": r2["chunks_per_s"], "ray_2_vs_local": r2["chunks_per_s"] / local["chunks_per_s"],
                     "ray_1_startup_s": r1["startup_seconds"], "ray_2_startup_s": r2["startup_seconds"],
                     "ray_2_chunks_per_s_with_startup": r2["chunks_per_s_with_startup"]}, "identical_to_local": bool(same),
           "query_states": local["query_states"], "nfe_per_chunk_mean": float(np.mean(cfg.ks)), "runs": runs,
           "ks": cfg.ks, "cs": cfg.cs}
    _write(out_dir, "scale", doc)


def bench_runs(tmp: Path, quick: bool) -> dict:
    """Runs per hour of short train-offline runs, local processes against Ray tasks, and the projection to more nodes."""
    import sys

    from eqrl_offline.data import ingest
    from eqrl_offline.experiments.runner import Dispatcher, project_runs_per_h

    store = tmp / "runs-store"
    ingest(DATASET, store)
    n, steps = (4, 40) if quick else (8, 100)
    eqrl = str(Path(sys.executable).with_name("eqrl"))

    def cmds(tag: str) -> list[list[str]]:
        return [[eqrl, "train-offline", str(store), "--sampler", str(BASE), "--steps", str(steps), "--seed", str(i),
                 "--out", str(tmp / f"run-{tag}-{i}"), "--force", "--set", "warmup_queries=64"] for i in range(n)]

    out = {}
    for engine in ("local", "ray"):
        d = Dispatcher(engine, None, 2)
        d(cmds(engine))
        out[engine] = d
    ray_d = out["ray"]
    cost = sum(r.seconds for r in ray_d.records) / n
    return {"runs": n, "steps": steps, "local_runs_per_h": out["local"].runs_per_h(), "ray_runs_per_h": ray_d.runs_per_h(),
            "run_seconds_mean": cost, "overhead_seconds_per_run": max(ray_d.wall * 2 - cost * n, 0.0) / n,
            "projected_runs_per_h": {str(k): project_runs_per_h(ray_d.records, ray_d.wall, 2, k, 2) for k in (4, 16)}}


def bench_online(quick: bool, out_dir: Path) -> None:
    """``train-online`` env steps/s with its collection waves in this process (1 worker) and over 2 worker processes
    (``--workers 2``), the same run otherwise: EQRL from scratch on reach-wall-strict, 4 envs, SAC updates included."""
    from eqrl_offline.eqrl.config import build_config
    from eqrl_offline.online.io import run_to_folder
    from eqrl_offline.online.loop import OnlineSpec

    torch.set_num_threads(1)
    sampler, steps = "models/reach-wall-strict-v3-full", 800 if quick else 8000  # 8000: the online report's runs
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        for w in (1, 2):
            spec = OnlineSpec("reach-wall-strict-v3", sampler, build_config("metaworld", None, ["seed=0"]), env_steps=steps,
                              envs=4, workers=w, eval_every=steps, eval_episodes=4, max_steps=200)
            t0 = time.perf_counter()
            doc = run_to_folder(spec, Path(tmp) / f"w{w}")
            out[w] = {"seconds": time.perf_counter() - t0, "env_steps": doc["env_steps"], "grad_steps": doc["grad_steps"]}
    rate = {w: r["env_steps"] / r["seconds"] for w, r in out.items()}
    doc = {"env_steps": out[1]["env_steps"], "env_steps_per_s_1_worker": rate[1], "env_steps_per_s_2_workers": rate[2],
           "speedup": rate[2] / rate[1], "runs": {str(w): r for w, r in out.items()}, "env_steps_asked": steps}
    _write(out_dir, "online-bench", doc)


_NUMERICS_PROBE = """
import json, time, torch
from eqrl_offline.experiments.bench import BASE, _nfe_rate
from eqrl_offline.experiments.train_bench import make_agent
from eqrl_offline.eqrl.train import sac_update
from eqrl_offline.numerics import numerics
from eqrl_offline.sampler import load_sampler
torch.set_num_threads(THREADS)
cfg, agent = make_agent(200)
g = torch.Generator().manual_seed(0)
b = {"obs": torch.randn(256, 39, generator=g), "u": torch.rand(256, agent.u_dim, generator=g) * 2 - 1,
     "reward": torch.rand(256, generator=g), "next_obs": torch.randn(256, 39, generator=g),
     "length": torch.full((256,), 20.0), "done": torch.zeros(256)}
for _ in range(5):
    sac_update(agent, b)
t0 = time.perf_counter()
for _ in range(STEPS):
    sac_update(agent, b)
rate = STEPS / (time.perf_counter() - t0)
s = load_sampler(BASE)
print(json.dumps({"updates_per_s": rate, **{f"nfe_per_s_batch{n}": _nfe_rate(s, n, 10, SECONDS) for n in (25, 1024)},
                  **numerics()}))
"""

def bench_numerics(quick: bool, out_dir: Path) -> None:
    """The price of the oneMKL pin (``eqrl_offline/numerics.py``): SAC updates/s (full latent, batch 256, M = 10) and
    the base sampler's NFE/s (K = 10, batch 25 as in eval, and 1024) at 1 thread (train-offline's and eval's) and 2,
    under ``MKL_CBWR=COMPATIBLE`` (the package's default), ``AVX2`` and ``AUTO`` (the CPU's own kernels), each round a
    fresh process per branch (the branch is read once, at start), the order rotating."""
    import json
    import subprocess
    import sys

    from eqrl_offline.numerics import MKL_BRANCH

    steps, rounds, seconds = (10, 2, 0.5) if quick else (40, 5, 2.0)
    branches = (MKL_BRANCH, *(b for b in ("AVX2", "AUTO") if b != MKL_BRANCH))
    runs: dict[str, dict[str, list[dict]]] = {t: {b: [] for b in branches} for t in ("1", "2")}
    info = {}
    for i in range(rounds):
        for threads in runs:
            for branch in branches[i % len(branches):] + branches[:i % len(branches)]:
                code = _NUMERICS_PROBE.replace("STEPS", str(steps)).replace("THREADS", threads).replace(
                    "SECONDS", str(seconds))
                r = subprocess.run([sys.executable, "-c", code], env={**os.environ, "MKL_CBWR": branch}, check=True,
                                   capture_output=True, text=True)
                doc = json.loads(r.stdout.strip().splitlines()[-1])
                runs[threads][branch].append({k: doc.pop(k) for k in RATES})
                info.setdefault(branch, {})[threads] = doc
    med = {t: {b: {k: float(np.median([x[k] for x in v])) for k in RATES} for b, v in r.items()} for t, r in runs.items()}
    ratio = {t: {b: {k: v[k] / m["AUTO"][k] for k in RATES} for b, v in m.items()} for t, m in med.items()}
    doc = {"median": med, "rounds": runs, "default": MKL_BRANCH, "ratio_to_auto": ratio, "numerics": info}
    _write(out_dir, "numerics-bench", doc)


def _aloha_env_rate(env, actions) -> float:
    """Control steps/s of the state-only env over ``actions`` from the held-out seed."""
    from eqrl_offline.experiments.aloha_experts import HELD_OUT
    from eqrl_offline.sim.aloha_env import reset_aloha

    reset_aloha(env, HELD_OUT)
    t0 = time.perf_counter()
    for a in actions:
        env.step(a)
    return len(actions) / (time.perf_counter() - t0)


def _aloha_raw_rate(env, ctrls, n_sub: int) -> float:
    """The same control period as raw physics: the actuator targets set, ``n_sub`` MuJoCo steps."""
    from eqrl_offline.experiments.aloha_experts import HELD_OUT
    from eqrl_offline.sim.aloha_env import reset_aloha

    reset_aloha(env, HELD_OUT)
    t0 = time.perf_counter()
    for c in ctrls:
        env.physics.set_control(c)
        env.physics.step(n_sub)
    return len(ctrls) / (time.perf_counter() - t0)


def bench_aloha(quick: bool, out_dir: Path) -> None:
    """gym-aloha's scenes: the state-only env's control steps/s against raw ``physics.step`` of the same scene over the
    same control period (the same joint targets, the same sub-steps), interleaved rounds; and the top camera's render."""
    from eqrl_offline.experiments.aloha_experts import HELD_OUT, episode
    from eqrl_offline.sim.aloha_env import ALOHA_TASKS, make_aloha, reset_aloha
    from eqrl_offline.sim.aloha_expert import AlohaExpert
    from eqrl_offline.sim.cameras import CameraRig

    rounds, sizes = (3 if quick else 7), (64, 224, 480)
    tasks = {}
    for task in ALOHA_TASKS:
        env = make_aloha(task)
        actions, _ = episode(env, AlohaExpert(task, np.random.default_rng(0)), HELD_OUT)
        phys, inner = env.physics, env._env
        n_sub = int(round(inner.control_timestep() / phys.timestep()))
        ctrls = []
        reset_aloha(env, HELD_OUT)
        for a in actions:  # the actuator targets the task writes for each action (its before_step)
            inner.task.before_step(a, phys)
            ctrls.append(phys.data.ctrl.copy())
            env.step(a)

        rates = {"env": [], "raw": []}
        for _ in range(rounds):
            rates["env"].append(_aloha_env_rate(env, actions))
            rates["raw"].append(_aloha_raw_rate(env, ctrls, n_sub))
        med = {k: float(np.median(v)) for k, v in rates.items()}
        render, frames = {}, 20 if quick else 100
        for size in sizes:
            hw = (size, size) if size != 480 else (480, 640)
            rig = CameraRig(env, ("top",), hw)  # what record --camera and eval's image inputs use
            rig.frames()
            t0 = time.perf_counter()
            for _ in range(frames):
                rig.frames()
            render[f"{hw[0]}x{hw[1]}"] = (time.perf_counter() - t0) / frames * 1e3
            rig.close()
        tasks[task] = {"control_steps_per_s": med["env"], "raw_steps_per_s": med["raw"],
                       "overhead": med["raw"] / med["env"] - 1, "sub_steps": n_sub, "rounds": rates,
                       "render_top_ms": render}
    _write(out_dir, "aloha-bench", {"rounds": rounds, "tasks": tasks, "threads": torch.get_num_threads()})


def bench_lerobot(quick: bool, out_dir: Path) -> None:
    """``eqrl eval --sim lerobot:...`` against LeRobot's own rollout (``experiments/lerobot_bench.py``)."""
    from eqrl_offline.experiments.lerobot_bench import bench

    _write(out_dir, "lerobot-eval-bench", bench(quick))


BENCHES = {"aloha": bench_aloha, "lerobot": bench_lerobot, "ingest": bench_ingest, "sampler": bench_sampler, "score": bench_score, "train": bench_train, "eval": bench_eval,
           "scale": bench_scale, "online": bench_online, "numerics": bench_numerics}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("which", nargs="+", choices=[*BENCHES, "all"])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--report-dir", default="reports", help="where the <bench>.md + .json reports go")
    a = ap.parse_args()
    from eqrl_offline.quiet import quiet_libraries

    quiet_libraries()
    for name in BENCHES if "all" in a.which else a.which:
        BENCHES[name](a.quick, Path(a.report_dir))


if __name__ == "__main__":
    main()
