"""``eqrl sensitivity``: ground-truth compute sensitivity of held-out states, measured by branching queries in the
simulator (``sim/branching.py``), against the adaptor's difficulty signals, with the oracle allocator
(``analysis/sensitivity.py``). The document :func:`measure` returns is ``reports/compute-sensitivity-<task>.json``."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from eqrl_offline.analysis.sensitivity import (
    amortized_nfe,
    best_uniform,
    oracle,
    oracle_crossfit,
    sensitivities,
    spearman,
    spearman_test,
)
from eqrl_offline.errors import EqrlError
from eqrl_offline.sim.branching import (
    BRANCHES,
    BranchSpec,
    base_episodes,
    branch_cells,
    branch_outcomes,
    branch_states,
)
from eqrl_offline.sim.evaluate import eval_seeds


def adaptor_signals(agent, obs: np.ndarray) -> dict[str, np.ndarray]:
    """q_std(o), s(o) (the adaptor's saved running statistics, not updated) and its mode schedule (K, C) per state."""
    import torch

    torch.manual_seed(0)
    d = agent.act(obs.astype(np.float32), deterministic=True, update_stats=False, deterministic_z=True)
    return {"q_std": d.q_std.numpy(), "s": d.s.numpy(), "K": d.K.numpy(), "C": d.C.numpy()}


def check(sampler, cells: dict[str, tuple[int, int]], episodes: int, rollouts: int, per_episode: int | None) -> None:
    (k_min, c0), (k0, _), (k_max, _), (_, c_min), (_, c_max) = (cells[b] for b in BRANCHES)
    if not (k_min <= k0 <= k_max and c_min <= c0 <= c_max):
        raise EqrlError("--bounds", f"need K_MIN <= K0 <= K_MAX and C_MIN <= C0 <= C_MAX, got K {k_min} <= {k0} <= "
                                    f"{k_max}, C {c_min} <= {c0} <= {c_max}")
    if episodes < 1:
        raise EqrlError("--episodes", f"expected at least 1 base episode, got {episodes}")
    if not 1 <= rollouts <= 999:
        raise EqrlError("--rollouts", f"expected 1..999 rollouts per branch, got {rollouts}")
    if per_episode is not None and per_episode < 1:
        raise EqrlError("--per-episode", f"expected at least 1 state per episode, got {per_episode}")
    for name, (k, c) in cells.items():
        if k < 1 or c < 1:
            raise EqrlError("--bounds", f"branch {name}: K = {k}, C = {c}; both must be >= 1")
        if c > sampler.horizon:
            raise EqrlError("--bounds", f"branch {name}: C = {c} exceeds the sampler's horizon H = {sampler.horizon}")


def measure(task: str, sampler_dir: Path, adaptor: Path | None, *, base: tuple[int, int] | None = None,
            bounds: tuple[int, int, int, int] | None = None, episodes: int = 10, eval_seed: int = 3,
            rollouts: int = 8, per_episode: int | None = None, workers: int = 2, latent_seed: int = 0,
            raw_units: bool = False, cameras: dict[str, str] | None = None, on_stage=None, sim: str = "metaworld") -> dict:
    """Branch every query state of ``episodes`` held-out base episodes (eval seed index ``eval_seed``) at the five
    cells from ``bounds`` = (K_min, K_max, C_min, C_max) around ``base`` = (K0, C0) (defaults: the adaptor's, else, for
    a LeRobot policy in LeRobot's env, its own (K0, C0) with bounds (1, 2·K0, C0 // 4, C0), else the metaworld
    preset's)."""
    from eqrl_offline.eqrl.config import build_config
    from eqrl_offline.eqrl.policy_io import read_adaptor_config
    from eqrl_offline.sampler import load_sampler

    if sim == "lerobot":  # the env first: loading a policy can take minutes
        from eqrl_offline.sim.lerobot_env import check_spec

        check_spec(task)
    sampler = load_sampler(sampler_dir, raw_units=raw_units)
    pre = build_config("metaworld")
    src = read_adaptor_config(Path(adaptor))[0] if adaptor is not None else {}
    native = getattr(sampler, "native_cell", None) if sim == "lerobot" and not src else None
    if native is not None:  # a LeRobot policy in its own env: around the (K, C) it runs at there
        k0, c0 = base if base is not None else native
        bounds = bounds or (1, 2 * k0, max(1, c0 // 4), c0)
    if bounds is None:
        bounds = tuple(int(src.get(k, getattr(pre, k))) for k in ("k_min", "k_max", "c_min", "c_max"))
    k0, c0 = base if base is not None else (native or (int(src.get("k0", pre.k0)), int(src.get("c0", pre.c0))))
    cells = branch_cells(k0, c0, *bounds)
    check(sampler, cells, episodes, rollouts, per_episode)
    agent = None
    if adaptor is not None:  # refused before any rollout when it does not fit the sampler or is unfinished
        from eqrl_offline.eqrl.policy_io import load_agent

        agent, _ = load_agent(adaptor, sampler, allow_partial=False)
    spec = BranchSpec(task, str(sampler_dir), cells, k0, c0, rollouts=rollouts, workers=workers,
                      latent_seed=latent_seed, raw_units=raw_units, cameras=dict(cameras or {}), sim=sim)
    stage = on_stage or (lambda msg: None)
    stage(f"{episodes} base episodes at (K0, C0) = ({k0}, {c0})")
    base = base_episodes(spec, eval_seeds(episodes, eval_seed), sampler)
    states = branch_states(base, per_episode)
    if not states:
        raise EqrlError("--episodes", "the base episodes gave no query state to branch")
    stage(f"{len(states)} states x {len(BRANCHES)} branches x {rollouts} rollouts")
    outcomes = branch_outcomes(spec, states)
    sig = adaptor_signals(agent, np.stack([s.obs for s in states])) if agent is not None else None
    doc = {"task": task, "sampler": str(sampler_dir), "adaptor": str(adaptor) if adaptor else None,
           "k0": k0, "c0": c0, "cells": {b: list(cells[b]) for b in BRANCHES}, "episodes": episodes,
           "eval_seed": eval_seed, "rollouts": rollouts, "states": len(states),
           "base_episode_success": float(np.mean([r.success for r in base]))}
    doc["per_state"] = [{"episode": s.episode, "seed": s.seed, "j": s.j, "t": s.t, "base_episode_success": s.base_success,
                         "outcomes": {b: outcomes[i, n].astype(int).tolist() for n, b in enumerate(BRANCHES)},
                         **({k: float(v[i]) for k, v in sig.items()} if sig is not None else {})}
                        for i, s in enumerate(states)]
    return derive(doc)


def derive(doc: dict) -> dict:
    """Every figure of the report from its per-state rollout outcomes and adaptor signals (so a report can be
    re-derived from its JSON alone): success per branch, sensitivities, Spearman, the oracles, the uniform cut."""
    order = list(BRANCHES)
    rows = doc["per_state"]
    outcomes = np.array([[r["outcomes"][b] for b in order] for r in rows], dtype=float)
    p = outcomes.mean(axis=2)
    for r, pi in zip(rows, p, strict=True):
        r.update({f"p_{b}": float(pi[n]) for n, b in enumerate(order)})
    sens = sensitivities(p, BRANCHES)
    cell_list = [tuple(doc["cells"][b]) for b in order]
    doc["branch_success"] = {b: float(p[:, i].mean()) for i, b in enumerate(order)}
    doc["mean_sensitivity"] = {k: float(v.mean()) for k, v in sens.items()}
    doc["frac_states"] = {"k_cut_hurts": float((sens["k_cut"] > 0).mean()), "k_more_helps": float((sens["k_more"] > 0).mean()),
                          "shorter_c_helps": float((sens["c"] > 0).mean()),
                          "insensitive": float(((sens["k"] == 0) & (sens["c"] == 0)).mean())}
    budget, spear = doc["k0"] / doc["c0"], {}
    if doc.get("adaptor"):
        sig = {k: np.array([r[k] for r in rows]) for k in ("q_std", "s", "K", "C")}
        budget = amortized_nfe(sig["K"], sig["C"])
        pairs = {"q_std": ("q_std", "k"), "s": ("s", "k"), "eqrl_K": ("K", "k"), "eqrl_C": ("C", "c")}
        tests = {name: spearman_test(sig[a], sens[b]) for name, (a, b) in pairs.items()}
        spear = {name: t[0] for name, t in tests.items()}
        doc["spearman_p"] = {name: t[1] for name, t in tests.items()}
        doc["spearman_all"] = {f"{a}~{b}": spearman(sig[a], sens[b]) for a in sig for b in ("k", "c", "k_cut", "k_more")}
        doc["eqrl"] = {"nfe": budget, "mean_K": float(sig["K"].mean()), "mean_C": float(sig["C"].mean())}
    doc["spearman"] = spear
    doc["budget_nfe"] = budget
    base = order.index("base")
    orc = oracle(p, cell_list, budget, base)
    doc["oracle_in_sample"] = {"success": orc["success"], "rel_nfe": orc["nfe"], "feasible": orc["feasible"],
                               "branch_counts": dict(zip(order, orc["branch_counts"], strict=True))}
    cf = oracle_crossfit(outcomes, cell_list, budget, base) if outcomes.shape[2] >= 2 else None
    doc["oracle"] = ({"success": cf["success"], "rel_nfe": cf["nfe"], "cross_fitted": True} if cf else
                     {"success": orc["success"], "rel_nfe": orc["nfe"], "cross_fitted": False})
    doc["uniform_at_budget"] = best_uniform(p, cell_list, budget, tuple(order))
    return doc
