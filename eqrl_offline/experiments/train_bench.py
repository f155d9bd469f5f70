"""The SAC update against its limit (``make bench`` → ``reports/train-bench.md/.json``), measured in one run.

For the full (w ∈ R^{H×A}, 200 wide) and the tiled latent (w ∈ R^A) at the paper table's settings (batch 256, M = 10,
hidden 128): FLOP per update (``torch.utils.flop_counter.FlopCounterMode``), update rate and FLOP/s, the FLOP/s of a
``torch.bmm`` with the critic's own shapes (the matmul ceiling here), their ratio, and a ``torch.profiler`` breakdown of
the rest. The reference update (``experiments/reference_update.py``, the first version: a transposed critic layout, the
encoder run twice, the critic's weight gradients of the actor loss computed and discarded, a per-parameter target
update) is timed interleaved with the current one, on copies of one agent, so ``speedup_vs_reference`` is a ratio from
one run; both give the same numbers (``tests/test_eqrl_agent.py``).
"""

from __future__ import annotations

import copy
import statistics
import time

import numpy as np
import torch

OBS_DIM = 39


def make_agent(w_dim: int):
    from eqrl_offline.eqrl.agent import EQRLAgent
    from eqrl_offline.eqrl.config import build_config

    cfg = build_config("metaworld", overrides=["num_qs=10", "batch=256"])
    torch.manual_seed(0)
    return cfg, EQRLAgent(cfg, OBS_DIM, w_dim, np.zeros(OBS_DIM), np.ones(OBS_DIM))


def fixed_batch(w_dim: int, n: int = 256) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(1)
    return {"obs": torch.randn(n, OBS_DIM, generator=g), "u": torch.rand(n, w_dim + 2, generator=g) * 2 - 1,
            "reward": torch.randn(n, generator=g), "next_obs": torch.randn(n, OBS_DIM, generator=g),
            "length": torch.full((n,), 20.0), "done": torch.zeros(n)}


def updates() -> dict[str, object]:
    from eqrl_offline.eqrl.train import sac_update
    from eqrl_offline.experiments.reference_update import reference_sac_update

    return {"current": sac_update, "reference": reference_sac_update}


def update_gflop(agent, b, which: str) -> float:
    from torch.utils.flop_counter import FlopCounterMode

    from eqrl_offline.experiments.reference_update import reference_agent

    a = copy.deepcopy(agent) if which == "current" else reference_agent(agent)
    with FlopCounterMode(display=False) as fc:
        updates()[which](a, b)
    return fc.get_total_flops() / 1e9


def bmm_gflop_per_s(members: int, n: int, d_in: int, hidden: int, seconds: float) -> float:
    """FLOP/s of one batched matmul with the critic's first-layer shapes: (M, B, d_in) @ (M, d_in, hidden)."""
    x, w = torch.randn(members, n, d_in), torch.randn(members, d_in, hidden)
    torch.bmm(x, w)
    k, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        torch.bmm(x, w)
        k += 1
    return 2 * members * n * d_in * hidden * k / (time.perf_counter() - t0) / 1e9


def compiled_copy(agent):
    """A copy of ``agent`` whose losses go through ``torch.compile`` (``compile_update``, eqrl/compiled.py)."""
    a = copy.deepcopy(agent)
    a.compile_losses(strict=True)
    return a


def first_call_s(agent, b) -> float:
    """Seconds of an agent's first update: for a compiled agent, the compile (dynamo, AOT autograd, inductor)."""
    from eqrl_offline.eqrl.train import sac_update

    t0 = time.perf_counter()
    sac_update(agent, b)
    return time.perf_counter() - t0


def compile_seconds(latent: str, cache: str) -> float:
    """The compile as a new run pays it: a fresh process, inductor's cache at ``cache`` (``python -m
    eqrl_offline.experiments.train_bench LATENT``); its first compiled update, less the eager update's time."""
    import os
    import subprocess
    import sys

    env = {**os.environ, "TORCHINDUCTOR_CACHE_DIR": cache}
    r = subprocess.run([sys.executable, "-m", "eqrl_offline.experiments.train_bench", latent], env=env, check=True,
                       capture_output=True, text=True)
    return float(r.stdout.strip().splitlines()[-1])


def rates(agent, b, steps: int, rounds: int, compiled=None, bmm=None) -> dict[str, float]:
    """Updates/s of the current and the reference update (and of ``compiled``, an agent already compiled and warm),
    each on its own copy of ``agent``, interleaved over ``rounds`` (the order alternates from round to round, so a
    drift of the machine's speed hits all alike), with ``bmm()`` (GFLOP/s of the matmul bound) measured in each round
    too; medians, each speed-up as the median of the per-round ratios with their range, and ``per_round``."""
    from eqrl_offline.eqrl.train import sac_update
    from eqrl_offline.experiments.reference_update import reference_agent

    fns = updates()
    agents = {"current": copy.deepcopy(agent), "reference": reference_agent(agent)}
    if compiled is not None:
        fns["compiled"], agents["compiled"] = sac_update, compiled
    out: dict[str, list[float]] = {k: [] for k in fns}
    for k, f in fns.items():
        f(agents[k], b)
    if bmm is not None:
        out["bmm"] = []
    for r in range(rounds):
        for k in (list(out) if r % 2 == 0 else list(out)[::-1]):
            if k == "bmm":
                out[k].append(bmm())
                continue
            t0 = time.perf_counter()
            for _ in range(steps):
                fns[k](agents[k], b)
            out[k].append(steps / (time.perf_counter() - t0))

    def ratio(num: str, den: str) -> tuple[float, list[float]]:
        rs = [n / d for n, d in zip(out[num], out[den], strict=True)]
        return statistics.median(rs), [min(rs), max(rs)]

    res = {**{k: statistics.median(v) for k, v in out.items()}, "rounds": rounds, "per_round": out}
    res["speedup"], res["speedup_range"] = ratio("current", "reference")
    if compiled is not None:
        res["compiled_speedup"], res["compiled_speedup_range"] = ratio("compiled", "current")
    return res


def breakdown(agent, b, steps: int) -> dict[str, float]:
    """Share of the update's wall time per kind of work (torch.profiler self CPU time; the rest is Python)."""
    from torch.profiler import ProfilerActivity, profile

    from eqrl_offline.eqrl.train import sac_update

    kinds = {"matmul": ("mm", "bmm", "addmm", "baddbmm", "matmul", "linear"), "layer_norm": ("layer_norm", "native_layer_norm"),
             "activations": ("silu", "tanh", "softplus", "exp", "log", "clamp"),
             "adam": ("_foreach", "_fused_adam", "adam", "lerp", "addcdiv"),
             "reductions": ("sum", "mean", "std", "var", "sort", "argsort")}
    t0 = time.perf_counter()
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        for _ in range(steps):
            sac_update(agent, b)
    wall_us = (time.perf_counter() - t0) * 1e6
    acc = dict.fromkeys(kinds, 0.0) | {"other ops": 0.0}
    for ev in prof.key_averages():
        name = ev.key.lower().removeprefix("aten::")
        if ev.key.startswith("aten::") is False:
            continue
        kind = next((k for k, pats in kinds.items() if any(name == p or name.startswith(p) for p in pats)), "other ops")
        acc[kind] += ev.self_cpu_time_total
    acc["python and dispatch"] = max(wall_us - sum(acc.values()), 0.0)
    return {k: v / wall_us for k, v in acc.items()}


def measure(latent: str, quick: bool) -> dict:
    """Every figure for one latent. The compile is timed twice, each in a new process: first into an empty inductor
    cache (``cold``: what a fresh machine pays once), then from that cache (``warm``: what each later run pays)."""
    import tempfile

    w_dim = {"full": 200, "tiled": 4}[latent]
    cfg, agent = make_agent(w_dim)
    b = fixed_batch(w_dim)
    with tempfile.TemporaryDirectory() as cache:
        cold, warm = compile_seconds(latent, cache), compile_seconds(latent, cache)
    fast = compiled_copy(agent)
    flop, flop_ref = update_gflop(agent, b, "current"), update_gflop(agent, b, "reference")

    def bmm():
        return bmm_gflop_per_s(cfg.num_qs, cfg.batch, OBS_DIM + w_dim + 2, cfg.hidden, 0.1 if quick else 0.25)

    r = rates(agent, b, steps=5 if quick else 15, rounds=2 if quick else 24, compiled=fast, bmm=bmm)
    per = r["per_round"]

    def fraction(which: str) -> tuple[float, list[float]]:
        """FLOP/s of the update over the bmm's, each round's pair measured side by side: the median, and the range."""
        fs = [flop * u / m for u, m in zip(per[which], per["bmm"], strict=True)]
        return statistics.median(fs), [min(fs), max(fs)]

    (f_eager, f_eager_range), (f_comp, f_comp_range) = fraction("current"), fraction("compiled")
    bmm = r["bmm"]
    saved_per_step = 1 / r["current"] - 1 / r["compiled"]
    return {"w_dim": w_dim, "updates_per_s": r["current"], "reference_updates_per_s": r["reference"],
            "compiled_updates_per_s": r["compiled"],
            "speedup_vs_reference": r["speedup"], "speedup_range": r["speedup_range"], "rounds": r["rounds"],
            "compiled_speedup": r["compiled_speedup"], "compiled_speedup_range": r["compiled_speedup_range"],
            "compile_s_cold": cold, "compile_s_warm": warm,
            "break_even_steps_cold": cold / saved_per_step if saved_per_step > 0 else None,
            "break_even_steps_warm": warm / saved_per_step if saved_per_step > 0 else None,
            "gflop_per_update": flop, "reference_gflop_per_update": flop_ref,
            "update_gflop_per_s": flop * r["current"], "compiled_gflop_per_s": flop * r["compiled"],
            "bmm_gflop_per_s": bmm, "fraction_of_bmm_eager": f_eager, "fraction_of_bmm_eager_range": f_eager_range,
            "fraction_of_bmm_compiled": f_comp, "fraction_of_bmm_compiled_range": f_comp_range,
            "breakdown": breakdown(agent, b, 3 if quick else 8)}


if __name__ == "__main__":  # compile_seconds' child: one latent's compile, in seconds, on stdout
    import os
    import sys

    torch.set_num_threads(int(os.environ.get("EQRL_THREADS", "2")))
    _, _agent = make_agent({"full": 200, "tiled": 4}[sys.argv[1]])
    _b = fixed_batch(_agent.w_dim)
    eager_s = min(first_call_s(copy.deepcopy(_agent), _b) for _ in range(3))
    print(first_call_s(compiled_copy(_agent), _b) - eager_s)
