"""The paper's comparison (Table 1, Figure 6) on our simulator: ``python -m eqrl_offline.experiments.paper_table``.

For each task and training seed: train DSRL, EQRL and the ablations (same command, other presets) with five
checkpoints along training; evaluate every checkpoint closed loop (success AUC = mean success over the checkpoints)
and the final adaptor on 50 held-out episodes of eval seed index = training seed. Every adaptor row takes the mode of
its schedule heads (a deterministic schedule); ``eqrl-sampled`` is the same EQRL adaptor with them sampled, as in
training. Given the task's scores table, the rows that need EQRL's closed-loop NFE come next, on the same seeds:

- ``proxy-fixed``: the fixed (K, C) the offline proxy ranks best at K/C ≤ EQRL's closed-loop NFE, Gaussian w;
- ``dsrl-proxy-cell``: DSRL steering w at that cell (what a user does instead of learning a schedule);
- ``matched-nfe-dsrl``: DSRL at the cell the proxy ranks best among those whose K/C is nearest EQRL's closed-loop NFE.

Every row but EQRL's gets its Fisher exact p against EQRL, a seed-bootstrap CI of the success difference and a verdict
(``stats.verdict``); over tasks, a Cochran–Mantel–Haenszel test per row.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from eqrl_offline.experiments.eval_runs import eqrl_cmd, evaluate_all, seed_row
from eqrl_offline.experiments.runner import Dispatcher, RunFailed
from eqrl_offline.report.eval_report import base_schedule_name
from eqrl_offline.report.paper_table import ABLATIONS, write_report
from eqrl_offline.stats import (
    cmh_test,
    fisher_p,
    holm,
    seed_bootstrap_diff_ci,
    seed_level_verdict,
    wilson_interval,
)
from eqrl_offline.stats import verdict as sig_verdict

METHODS = ("dsrl", "eqrl", "steps-only", "chunks-only", "budget-only")  # trained first, at the preset's (K0, C0)
CELL_METHODS = ("dsrl-proxy-cell", "matched-nfe-dsrl")  # DSRL at a cell picked from EQRL's closed-loop NFE
PRESET = {"eqrl": "metaworld", "dsrl-proxy-cell": "dsrl", "matched-nfe-dsrl": "dsrl"}
CHECKPOINTS = 5


def train_cmd(store: str, sampler: str, method: str, seed: int, steps: int, out: Path, extra: list[str]) -> list[str]:
    return eqrl_cmd("train-offline", store, "--sampler", sampler, "--preset", PRESET.get(method, method), "--steps", str(steps),
                    "--seed", str(seed), "--out", str(out), "--force", "--set",
                    f"checkpoint_every={max(steps // CHECKPOINTS, 1)}", *extra)


def cell_overrides(k: int, c: int) -> list[str]:
    """``--set`` pairs that make DSRL run at (K, C): the cell as (K0, C0), the bounds widened to hold it."""
    from eqrl_offline.eqrl.config import build_config

    cfg = build_config("dsrl")
    pairs = {"k0": k, "c0": c, "k_min": min(cfg.k_min, k), "k_max": max(cfg.k_max, k), "c_min": min(cfg.c_min, c),
             "c_max": max(cfg.c_max, c)}
    return [a for key, v in pairs.items() for a in ("--set", f"{key}={v}")]


def adaptor_method(path: Path, schedule: str = "mode") -> str:
    """An eval ``--method`` value for an adaptor: its schedule heads at their mode (the headline) or sampled."""
    return f"mode:{path}" if schedule == "mode" else str(path)


def training_nfe_curve(adaptor: Path) -> list[list[float]]:
    """[step, episode NFE] pairs from an adaptor's training log."""
    import polars as pl

    m = pl.read_parquet(adaptor / "metrics.parquet").select("step", "episode_nfe").drop_nans()
    return m.rows()


def trained(adaptor: Path, steps: int, method: str = "eqrl", cell: tuple[int, int] | None = None) -> bool:
    """An adaptor folder whose run reached ``steps`` with the settings ``train_cmd`` passes now (preset, checkpoint
    interval, and the cell of a DSRL-at-a-cell row), so --reuse can skip training it again."""
    path = adaptor / "config.json"
    if not path.is_file():
        return False
    doc = json.loads(path.read_text())
    cfg = doc.get("eqrl", {})
    want = {"preset": PRESET.get(method, method), "checkpoint_every": max(steps // CHECKPOINTS, 1)}
    if cell is not None:
        want |= {"k0": cell[0], "c0": cell[1]}
    return doc.get("step") == steps and all(cfg.get(k) == v for k, v in want.items())


def profile_means(rows: list[dict]) -> dict[str, float]:
    """Mean modeled time per latency profile over the seeds' rows, for the profiles every row has (an eval log
    older than the profiles has none)."""
    common = set.intersection(*(set(r.get("time_s_by_profile", {})) for r in rows)) if rows else set()
    return {p: float(np.mean([r["time_s_by_profile"][p] for r in rows])) for p in sorted(common)}


def matched_cell(scores: str, nfe: float) -> tuple[int, int] | None:
    """The cell the offline proxy ranks best among the scored cells whose K/C is nearest ``nfe``."""
    import polars as pl

    from eqrl_offline.analysis.recommend import ranked
    from eqrl_offline.proxy.score import read_scores

    cells = ranked(read_scores(scores))
    if cells.height == 0:
        return None
    gap = (pl.col("K") / pl.col("C") - nfe).abs()
    near = cells.with_columns(gap.alias("gap")).filter(pl.col("gap") <= pl.col("gap").min() + 1e-9)
    best = near.row(0, named=True)  # ranked keeps the proxy's order
    return int(best["K"]), int(best["C"])


def proxy_fixed_cell(scores: str, max_nfe: float) -> tuple[int, int] | None:
    """The fixed (K, C) with K/C ≤ ``max_nfe`` that the offline proxy ranks best (``eqrl recommend``'s pick, the
    training reward's variant): a schedule chosen from the expert data alone, without simulation."""
    from eqrl_offline.analysis.recommend import ranked
    from eqrl_offline.proxy.score import read_scores

    cells = ranked(read_scores(scores), max_nfe=max_nfe)
    if cells.height == 0:
        return None
    best = cells.row(0, named=True)
    return int(best["K"]), int(best["C"])


def method_row(rows: list[dict], checkpoints: list[int]) -> dict:
    """A method's row over seeds: pooled success and its Wilson CI, means of the rest."""
    succ = int(round(sum(r["success"] * r["n"] for r in rows)))
    n = sum(r["n"] for r in rows)
    return {"success": succ / n, "ci": list(wilson_interval(succ, n)), "auc": float(np.mean([r["auc"] for r in rows])),
            "rel_nfe": float(np.mean([r["rel_nfe"] for r in rows])), "time_s": float(np.mean([r["time_s"] for r in rows])),
            "time_s_by_profile": profile_means(rows), "seeds": len(rows), "episodes": n, "per_seed": rows,
            "checkpoints": checkpoints, "mean_K": float(np.mean([r["mean_K"] for r in rows])),
            "mean_C": float(np.mean([r["mean_C"] for r in rows]))}


def adaptor_rows(task: str, sampler: str, methods: dict[str, Path], seeds: list[int], sdirs: dict, episodes: int,
                 ck_episodes: int, tag: str, dispatch: Dispatcher, reuse: bool, extra=None) -> dict:
    """Evaluate trained adaptors (``methods``: name -> folder under each seed's dir) at their checkpoints and at the
    end, schedule heads at their mode; ``extra(seed)``: more methods of the final eval (name -> --method value or None).
    Returns per-seed rows per method name and the gradient steps evaluated."""
    jobs, has_ck, ck_steps = [], {}, {}
    for seed in seeds:
        ckpts = {f"{m}@{ck.name}": adaptor_method(ck) for m, sub in methods.items()
                 for ck in sorted((sdirs[seed] / sub / "checkpoints").glob("step-*"))[:-1]}
        has_ck[seed] = bool(ckpts)
        if ckpts:
            jobs.append((task, sampler, ckpts, ck_episodes, seed, sdirs[seed] / f"eval-ckpt{tag}"))
        final = {m: adaptor_method(sdirs[seed] / sub) for m, sub in methods.items()} | (extra(seed) if extra else {})
        jobs.append((task, sampler, final, episodes, seed, sdirs[seed] / f"eval{tag}"))
    results = iter(evaluate_all(jobs, dispatch, reuse))
    per_seed: dict[str, list[dict]] = {}
    names = [*methods, *(extra(seeds[0]) if extra else {})]
    for seed in seeds:
        ck_res = next(results) if has_ck[seed] else {}
        final = next(results)
        for m in names:
            f = final[m]
            keys = sorted((k for k in ck_res if k.startswith(f"{m}@")), key=lambda k: int(k.rsplit("-", 1)[-1]))
            ck_steps[m] = [int(k.rsplit("-", 1)[-1]) for k in keys]
            curve = [ck_res[k]["success"] for k in keys] + [f["success"]]
            sub = methods.get(m)
            per_seed.setdefault(m, []).append(seed_row(f, curve, training_nfe_curve(sdirs[seed] / sub) if sub else []))
    return {"per_seed": per_seed, "checkpoints": ck_steps}


def task_table(task: str, store: str, sampler: str, seeds: list[int], steps: int, episodes: int, ck_episodes: int,
               work: Path, dispatch: Dispatcher, reuse: bool = True, scores: str | None = None) -> dict:
    """One task's rows. The runs go out in waves of independent runs (``dispatch``): every seed's adaptors at the
    preset's cell; their evals (checkpoints and final, with base and eqrl-sampled); then, given ``scores``, the cells
    picked from EQRL's closed-loop NFE, the two DSRL runs at them, and their evals with proxy-fixed. Runs already done
    (adaptors trained to ``steps``, evals of the same adaptors) are skipped."""
    sdirs = {seed: work / task / f"seed{seed}" for seed in seeds}
    dispatch([train_cmd(store, sampler, m, seed, steps, sdirs[seed] / m, []) for seed in seeds for m in METHODS
              if not (reuse and trained(sdirs[seed] / m, steps, m))])
    first = adaptor_rows(task, sampler, {m: m for m in METHODS}, seeds, sdirs, episodes, ck_episodes, "", dispatch, reuse,
                         extra=lambda seed: {"base": None, "eqrl-sampled": adaptor_method(sdirs[seed] / "eqrl", "sample")})
    per_seed, ck_steps = first["per_seed"], first["checkpoints"]
    ck_steps["eqrl-sampled"], ck_steps["base"] = [], []
    eqrl_nfe = float(np.mean([r["rel_nfe"] for r in per_seed["eqrl"]]))
    cells = {}
    if scores:
        cells = {"dsrl-proxy-cell": proxy_fixed_cell(scores, eqrl_nfe), "matched-nfe-dsrl": matched_cell(scores, eqrl_nfe)}
        cells = {m: c for m, c in cells.items() if c is not None}
    if cells:
        dispatch([train_cmd(store, sampler, m, seed, steps, sdirs[seed] / m, cell_overrides(*c)) for m, c in cells.items()
                  for seed in seeds if not (reuse and trained(sdirs[seed] / m, steps, m, c))])
        fixed = {f"fixed:{k},{c}": None for k, c in [cells["dsrl-proxy-cell"]]} if "dsrl-proxy-cell" in cells else {}
        second = adaptor_rows(task, sampler, {m: m for m in cells}, seeds, sdirs, episodes, ck_episodes, "-cells",
                              dispatch, reuse, extra=lambda seed: fixed)
        for name, rows in second["per_seed"].items():
            per_seed["proxy-fixed" if name.startswith("fixed:") else name] = rows
        ck_steps |= second["checkpoints"]
        ck_steps["proxy-fixed"] = []
    trained_rows = {*METHODS, *cells}  # their curves end at the final adaptor, after `steps` gradient steps
    out = {m: method_row(rows, ck_steps.get(m, []) + ([steps] if m in trained_rows else [])) for m, rows in per_seed.items()}
    for m in trained_rows:
        out[m]["band"] = band_of(sdirs[seeds[0]] / m)
    add_significance(out)
    pf = cells.get("dsrl-proxy-cell")
    return {"methods": out, "train_steps": steps, "proxy_fixed_cell": list(pf) if pf else None,
            "cells": {m: list(c) for m, c in cells.items()}, "eqrl_closed_loop_nfe": eqrl_nfe}


def add_peers(t: dict, task: str, store: str, sampler: str, scores: str | None, seeds: list[int], episodes: int,
              calib_episodes: int, work: Path, dispatch: Dispatcher, reuse: bool) -> None:
    """The training-free peers' rows (``experiments/peer_rows.py``), each at the knob setting tuned to EQRL's
    closed-loop NFE on a calibration seed, added to a task's table with their significance against EQRL."""
    from eqrl_offline.experiments.peer_rows import peer_rows

    cell = t.get("proxy_fixed_cell")
    per_seed, picks = peer_rows(task, store, sampler, scores, seeds, episodes, calib_episodes, work,
                                t["eqrl_closed_loop_nfe"], dispatch, reuse, tuple(cell) if cell else None)
    for family, rows in per_seed.items():
        t["methods"][family] = method_row(rows, [])
    t["peers"] = picks
    add_significance(t["methods"])


def band_of(adaptor: Path) -> dict:
    """The NFE band an adaptor trained under (None when its budget was off) and the K/C its bounds can reach."""
    from eqrl_offline.eqrl.config import config_from_dict
    from eqrl_offline.eqrl.policy_io import read_adaptor_config

    cfg = config_from_dict(read_adaptor_config(adaptor)[0], adaptor / "config.json")
    band = [cfg.nfe_lower, cfg.nfe_upper, cfg.nfe_upper_anneal] if cfg.use_budget else None
    return {"band": band, "reachable_nfe": list(cfg.reachable_nfe())}


def counts(row: dict) -> list[tuple[int, int]]:
    """Per seed (successes, episodes) of a method's row."""
    return [(int(round(r["success"] * r["n"])), int(r["n"])) for r in row["per_seed"]]


def add_significance(ms: dict) -> None:
    """Every row but EQRL's, against EQRL on the same held-out episodes, at the seed level (the unit of replication is
    the training seed, ``stats.seed_level_verdict``): the two-sided permutation p over the seeds' success rates,
    Holm-adjusted over the rows compared (``p_holm``, the verdict's), the smallest p the seed counts allow and the
    minimum detectable effect at 80 % power. Beside them, marked as such: the pooled-episode Fisher p (as if every
    episode were independent) and the seed-bootstrap 95 % CI of success(row) − success(EQRL). Every row keeps its
    per-seed (successes, episodes), from which the verdicts recompute (:func:`recompute_significance`)."""
    e = counts(ms["eqrl"])
    ms["eqrl"]["per_seed_counts"] = [list(x) for x in e]
    e_s, e_n = sum(s for s, _ in e), sum(n for _, n in e)
    raw = {}
    for m, row in ms.items():
        if m == "eqrl":
            continue
        c = counts(row)
        sl = seed_level_verdict(c, e)
        r_s, r_n = sum(s for s, _ in c), sum(n for _, n in c)
        row.update(per_seed_counts=[list(x) for x in c], p_seed=sl["p_value"], smallest_p=sl["smallest_p"],
                   mde_80=sl["mde_80"], diff_vs_eqrl=sl["diff"], p_pooled_fisher=fisher_p(r_s, r_n, e_s, e_n),
                   diff_ci_vs_eqrl=list(seed_bootstrap_diff_ci(c, e)) if len(c) == len(e) else None,
                   test="seed permutation, Holm over the rows compared")
        raw[m] = sl["p_value"]
    for m, p in holm(raw).items():
        ms[m]["p_holm"] = p
        ms[m]["vs_eqrl"] = sig_verdict(p, ms[m]["diff_vs_eqrl"])


def recompute_significance(methods: dict) -> dict[str, dict]:
    """The seed-level verdicts of a paper-table JSON's rows from their ``per_seed_counts`` alone (what anyone can check
    without the runs): {row: {"p_seed", "p_holm", "vs_eqrl"}}."""
    e = [tuple(x) for x in methods["eqrl"]["per_seed_counts"]]
    raw, diffs = {}, {}
    for m, row in methods.items():
        if m != "eqrl" and "per_seed_counts" in row:
            sl = seed_level_verdict([tuple(x) for x in row["per_seed_counts"]], e)
            raw[m], diffs[m] = sl["p_value"], sl["diff"]
    return {m: {"p_seed": raw[m], "p_holm": p, "vs_eqrl": sig_verdict(p, diffs[m])} for m, p in holm(raw).items()}


def significance_over_tasks(tasks: dict) -> dict:
    """Per row, a Cochran–Mantel–Haenszel test against EQRL with the tasks as strata (pooled seed counts: a
    pooled-episode test, which treats every episode as independent; the per-task verdicts are the seed-level ones)."""
    names = [m for m in next(iter(tasks.values()))["methods"] if m != "eqrl" and all(m in t["methods"] for t in tasks.values())]
    out = {}
    for m in names:
        strata = []
        for t in tasks.values():
            a, b = counts(t["methods"][m]), counts(t["methods"]["eqrl"])
            strata.append((sum(s for s, _ in a), sum(n for _, n in a), sum(s for s, _ in b), sum(n for _, n in b)))
        r = cmh_test(strata)
        diff = float(np.mean([a / an - b / bn for a, an, b, bn in strata]))
        out[m] = {**r, "mean_diff_vs_eqrl": diff, "vs_eqrl": sig_verdict(r["p_value"], diff), "tasks": len(strata)}
    return out


def verdict(ms: dict) -> dict:
    """The issue's target on one task: EQRL success >= DSRL's at >= 30 % lower Rel. NFE; every ablation below EQRL."""
    e, d = ms["eqrl"], ms["dsrl"]
    return {"target": bool(e["success"] >= d["success"] and e["rel_nfe"] <= 0.7 * d["rel_nfe"]),
            "ablations_below": bool(all(ms[a]["success"] < e["success"] for a in ABLATIONS if a in ms))}


def best_fixed_cell(out_dir: Path, task: str, max_nfe: float, label: str | None = None) -> dict | None:
    """The fixed (K, C) with K/C ≤ ``max_nfe`` of best closed-loop success in the task's fixed-schedule table
    (``base-schedule-<task>[-<label>].json``): a cell chosen in hindsight, from simulation (contrast:
    ``proxy_fixed_cell``, chosen offline)."""
    path = out_dir / f"{base_schedule_name(task, label)}.json"
    cells = [c for c in json.loads(path.read_text())["cells"] if c["rel_nfe"] <= max_nfe] if path.is_file() else []
    return {**max(cells, key=lambda c: (c["success"], -c["rel_nfe"])), "table": path.stem} if cells else None


def mean_over_tasks(tasks: dict) -> dict:
    """Per method: success, AUC and Rel. NFE averaged over tasks (each task weighs the same, as LIBERO-4Tasks does)."""
    names = [m for m in next(iter(tasks.values()))["methods"] if all(m in t["methods"] for t in tasks.values())]
    return {m: {k: float(np.mean([t["methods"][m][k] for t in tasks.values()])) for k in ("success", "auc", "rel_nfe", "time_s")}
            for m in names}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--task", action="append", required=True,
                    help="TASK=STORE=SAMPLER[=SCORES] (repeatable); SCORES: the store's scores table, for the proxy's fixed pick")
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--episodes", type=int, default=50)
    ap.add_argument("--ckpt-episodes", type=int, default=20)
    ap.add_argument("--work", default="runs/paper")
    ap.add_argument("--report-dir", default="reports")
    ap.add_argument("--peers", nargs="?", const="all", default=None, metavar="TASKS",
                    help="add the training-free peers (AAC, BID, DVAC, classifier-steps, the proxy's cell at w = 0) as rows, "
                         "each knob tuned to EQRL's closed-loop NFE on a calibration seed; on every task, or on TASKS "
                         "(comma-separated)")
    ap.add_argument("--calib-episodes", type=int, default=20, help="--peers: episodes per setting on the calibration seed")
    ap.add_argument("--name", default="paper-table", help="the report's file name (NAME.md / NAME.json)")
    ap.add_argument("--table-label", default=None, help="the fixed-schedule tables are base-schedule-<task>-LABEL.json "
                                                        "(eval --fixed-grid --label), for the hindsight best cell")
    ap.add_argument("--fresh", action="store_true", help="redo every run (default: skip adaptors already trained to --steps "
                                                          "and eval logs of the same adaptors, methods, episodes and seed)")
    ap.add_argument("--reuse", action="store_true", help=argparse.SUPPRESS)  # the default now; kept for old scripts
    ap.add_argument("--engine", choices=("local", "ray"), default="local", help="runs as local processes or as Ray tasks")
    ap.add_argument("--address", default=None, help="ray: an existing cluster (the work folder on shared storage)")
    ap.add_argument("--width", type=int, default=2, help="local: runs at a time; ray without --address: CPUs of the local Ray")
    a = ap.parse_args()
    if a.width < 1:
        ap.error(f"--width {a.width}: expected >= 1")
    if a.calib_episodes < 1:
        ap.error(f"--calib-episodes {a.calib_episodes}: expected >= 1")
    if a.address and a.engine != "ray":
        ap.error("--address is for --engine ray")
    try:
        seeds = [int(s) for s in a.seeds.split(",")]
    except ValueError:
        ap.error(f"--seeds {a.seeds!r}: expected integers like 0,1,2")
    specs = []
    peer_tasks = None if a.peers in (None, "all") else set(a.peers.split(","))
    for spec in a.task:  # every spec checked before any run
        parts = spec.split("=")
        if len(parts) not in (3, 4) or not all(parts):
            ap.error(f"--task {spec!r}: expected TASK=STORE=SAMPLER or TASK=STORE=SAMPLER=SCORES")
        specs.append(parts)
    if peer_tasks and not peer_tasks <= {p[0] for p in specs}:
        ap.error(f"--peers {a.peers!r}: expected tasks among the --task ones ({', '.join(p[0] for p in specs)})")
    tasks = {}
    dispatch = Dispatcher(a.engine, a.address, a.width)
    for task, store, sampler, *scores in specs:
        try:
            tasks[task] = task_table(task, store, sampler, seeds, a.steps, a.episodes, a.ckpt_episodes, Path(a.work), dispatch,
                                     not a.fresh, scores[0] if scores else None)
            if a.peers and (peer_tasks is None or task in peer_tasks):
                add_peers(tasks[task], task, store, sampler, scores[0] if scores else None, seeds, a.episodes,
                          a.calib_episodes, Path(a.work), dispatch, not a.fresh)
        except RunFailed as e:
            raise SystemExit(f"paper_table: {e}") from None
        print(f"{task}: {len(dispatch.records)} runs so far, {dispatch.runs_per_h():.0f} runs/h ({a.engine})", flush=True)
        every = max(a.steps // CHECKPOINTS, 1)
        note = (f"Training seeds {seeds}, {a.steps} gradient steps per adaptor, {a.episodes} held-out episodes per seed "
                f"(eval seed index = training seed), {CHECKPOINTS} checkpoints every {every} steps ({a.ckpt_episodes} "
                "episodes each before the last, for the AUC). Every adaptor row takes the mode of its schedule heads. "
                "Differences in parentheses are against DSRL; the last column is against EQRL.")
        out_dir = Path(a.report_dir)
        verdicts = {t: verdict(d["methods"]) for t, d in tasks.items()}
        best = {t: best_fixed_cell(out_dir, t, d["methods"]["eqrl"]["rel_nfe"], a.table_label) for t, d in tasks.items()}
        write_report(tasks, verdicts, mean_over_tasks(tasks), best, out_dir, note, significance_over_tasks(tasks), a.name)


if __name__ == "__main__":
    from eqrl_offline.quiet import quiet_libraries

    quiet_libraries()
    main()
