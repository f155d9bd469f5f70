"""The paper's comparison (Table 1, Figure 6) on our simulator: ``python -m eqrl_offline.experiments.paper_table``.

For each task and training seed: train DSRL, EQRL and the ablations (same command, other presets) with five
checkpoints along training; evaluate every checkpoint closed loop (success AUC = mean success over the checkpoints)
and the final adaptor on 50 held-out episodes of eval seed index = training seed. Every adaptor row takes the mode of
its schedule heads (a deterministic schedule); ``eqrl-sampled`` is the same EQRL adaptor with them sampled, as in
training. Given the task's scores table, the rows that need EQRL's closed-loop NFE come next, on the same seeds:

- ``proxy-fixed``: the fixed (K, C) the offline proxy ranks best at K/C ≤ EQRL's closed-loop NFE, Gaussian w;
- ``dsrl-proxy-cell``: DSRL steering w at that cell (what a user does instead of learning a schedule);
- ``matched-nfe-dsrl``: DSRL at the cell the proxy ranks best among those whose K/C is nearest EQRL's closed-loop NFE;
- given a calibration eval log of uniform cells (``--uniform``), ``best-uniform``: its best cell at K/C ≤ EQRL's
  closed-loop NFE, and ``dsrl-best-cell``: DSRL at that cell (the simplest thing a user would do instead);
- given a privileged phase schedule (``--privileged``), ``privileged``: the headroom a difficulty-aware schedule has,
  and the share of it each row closes.

``--rows`` trains a subset of the rows at the preset's cell and ``--set`` overrides every training run's config (an
NFE band, say). Every row but EQRL's gets its seed-level verdict against EQRL (``experiments/significance.py``).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from eqrl_offline.experiments.cells import (  # noqa: F401  (best_fixed_cell, proxy_fixed_cell: re-exported)
    best_fixed_cell,
    best_uniform_cell,
    headroom_fraction,
    hull_at_rows,
    matched_cell,
    proxy_fixed_cell,
)
from eqrl_offline.experiments.eval_runs import eqrl_cmd, evaluate_all, seed_row
from eqrl_offline.experiments.runner import Dispatcher, RunFailed, compute_record
from eqrl_offline.experiments.significance import (  # noqa: F401  (recompute_significance: re-exported)
    add_significance,
    recompute_significance,
    significance_over_tasks,
)
from eqrl_offline.experiments.table_options import (  # noqa: F401  (METHODS, TableOptions: re-exported)
    CELL_METHODS,
    METHODS,
    PRESET,
    TableOptions,
    cell_overrides,
    check_options,
)
from eqrl_offline.report.paper_table import ABLATIONS, write_report
from eqrl_offline.stats import wilson_interval

CHECKPOINTS = 5


def train_cmd(store: str, sampler: str, method: str, seed: int, steps: int, out: Path, extra: list[str]) -> list[str]:
    return eqrl_cmd("train-offline", store, "--sampler", sampler, "--preset", PRESET.get(method, method), "--steps", str(steps),
                    "--seed", str(seed), "--out", str(out), "--force", "--set",
                    f"checkpoint_every={max(steps // CHECKPOINTS, 1)}", *extra)


def adaptor_method(path: Path, schedule: str = "mode") -> str:
    """An eval ``--method`` value for an adaptor: its schedule heads at their mode (the headline) or sampled."""
    return f"mode:{path}" if schedule == "mode" else str(path)


def training_nfe_curve(adaptor: Path) -> list[list[float]]:
    """[step, episode NFE] pairs from an adaptor's training log."""
    import polars as pl

    m = pl.read_parquet(adaptor / "metrics.parquet").select("step", "episode_nfe").drop_nans()
    return m.rows()


def trained(adaptor: Path, steps: int, method: str = "eqrl", cell: tuple[int, int] | None = None,
            overrides: tuple[str, ...] = (), seed: int | None = None) -> bool:
    """An adaptor folder whose run reached ``steps`` with exactly the config ``train_cmd`` asks for now (the preset,
    the checkpoint interval, the cell of a DSRL-at-a-cell row and every ``--set`` override, every field compared), so
    a re-run can skip training it again."""
    import dataclasses

    from eqrl_offline.eqrl.config import build_config
    from eqrl_offline.errors import EqrlError

    path = adaptor / "config.json"
    if not path.is_file():
        return False
    doc = json.loads(path.read_text())
    pairs = [f"checkpoint_every={max(steps // CHECKPOINTS, 1)}", f"train_steps={steps}",
             *overrides, *(cell_overrides(*cell)[1::2] if cell else []), *([f"seed={seed}"] if seed is not None else [])]
    try:
        want = dataclasses.asdict(build_config(PRESET.get(method, method), overrides=pairs))
    except EqrlError:
        return False
    if seed is None:
        want.pop("seed")
    have = doc.get("eqrl", {})
    return doc.get("step") == steps and all(json.loads(json.dumps(v)) == have.get(k, object()) for k, v in want.items())


def profile_means(rows: list[dict]) -> dict[str, float]:
    """Mean modeled time per latency profile over the seeds' rows, for the profiles every row has (an eval log
    older than the profiles has none)."""
    common = set.intersection(*(set(r.get("time_s_by_profile", {})) for r in rows)) if rows else set()
    return {p: float(np.mean([r["time_s_by_profile"][p] for r in rows])) for p in sorted(common)}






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
               work: Path, dispatch: Dispatcher, reuse: bool = True, scores: str | None = None,
               opts: TableOptions = TableOptions()) -> dict:
    """One task's rows. The runs go out in waves of independent runs (``dispatch``): every seed's adaptors at the
    preset's cell (``opts.rows``); their evals (checkpoints and final, with base, eqrl-sampled and the privileged
    schedule); then the cells picked from EQRL's closed-loop NFE (by the proxy given ``scores``, the best uniform cell
    of ``opts.uniform``), the DSRL runs at them, and their evals with the cells themselves (proxy-fixed,
    best-uniform). Runs already done (adaptors trained to ``steps``, evals of the same adaptors) are skipped."""
    sdirs = {seed: work / task / f"seed{seed}" for seed in seeds}
    over = opts.set_args()
    dispatch([train_cmd(store, sampler, m, seed, steps, sdirs[seed] / m, over) for seed in seeds for m in opts.rows
              if not (reuse and trained(sdirs[seed] / m, steps, m, overrides=opts.overrides, seed=seed))])
    priv = {opts.privileged: None} if opts.privileged else {}
    first = adaptor_rows(task, sampler, {m: m for m in opts.rows}, seeds, sdirs, episodes, ck_episodes, "", dispatch, reuse,
                         extra=lambda seed: {"base": None, "eqrl-sampled": adaptor_method(sdirs[seed] / "eqrl", "sample"),
                                             **priv})
    per_seed, ck_steps = first["per_seed"], first["checkpoints"]
    if opts.privileged:
        per_seed["privileged"] = per_seed.pop(opts.privileged)
    for m in ("eqrl-sampled", "base", "privileged"):
        ck_steps[m] = []
    eqrl_nfe = float(np.mean([r["rel_nfe"] for r in per_seed["eqrl"]]))
    cells: dict[str, tuple[int, int]] = {}
    if scores:
        cells = {"dsrl-proxy-cell": proxy_fixed_cell(scores, eqrl_nfe), "matched-nfe-dsrl": matched_cell(scores, eqrl_nfe)}
    uniform = best_uniform_cell(opts.uniform, eqrl_nfe) if opts.uniform else None
    if uniform:
        cells["dsrl-best-cell"] = (uniform["K"], uniform["C"])
    cells = {m: c for m, c in cells.items() if c is not None}
    if cells:
        dispatch([train_cmd(store, sampler, m, seed, steps, sdirs[seed] / m, [*over, *cell_overrides(*c)])
                  for m, c in cells.items() for seed in seeds
                  if not (reuse and trained(sdirs[seed] / m, steps, m, c, opts.overrides, seed))])
        fixed = {row: cells[m] for row, m in (("proxy-fixed", "dsrl-proxy-cell"), ("best-uniform", "dsrl-best-cell"))
                 if m in cells}
        names = {f"fixed:{k},{c}": None for k, c in fixed.values()}
        second = adaptor_rows(task, sampler, {m: m for m in cells}, seeds, sdirs, episodes, ck_episodes, "-cells",
                              dispatch, reuse, extra=lambda seed: names)
        for row, (k, c) in fixed.items():  # one eval of a cell serves both rows when they pick the same one
            per_seed[row] = second["per_seed"][f"fixed:{k},{c}"]
            ck_steps[row] = []
        per_seed |= {m: rows for m, rows in second["per_seed"].items() if not m.startswith("fixed:")}
        ck_steps |= {m: v for m, v in second["checkpoints"].items() if not m.startswith("fixed:")}
    trained_rows = {*opts.rows, *cells}  # their curves end at the final adaptor, after `steps` gradient steps
    out = {m: method_row(rows, ck_steps.get(m, []) + ([steps] if m in trained_rows else [])) for m, rows in per_seed.items()}
    for m in trained_rows:
        out[m]["band"] = band_of(sdirs[seeds[0]] / m)
    add_significance(out)
    pf = cells.get("dsrl-proxy-cell")
    t = {"methods": out, "train_steps": steps, "proxy_fixed_cell": list(pf) if pf else None,
         "cells": {m: list(c) for m, c in cells.items()}, "eqrl_closed_loop_nfe": eqrl_nfe, "overrides": list(opts.overrides)}
    t["differs_from_paper"] = differs_from_paper(json.loads((sdirs[seeds[0]] / "eqrl" / "config.json").read_text()))
    if uniform:
        t["best_uniform_cell"] = uniform
    if opts.uniform:
        t["uniform_hull_at_rows"] = hull_at_rows(opts.uniform, {m: r["rel_nfe"] for m, r in out.items()
                                                                 if m not in ("best-uniform", "base")})
    if opts.privileged:
        t["privileged"] = opts.privileged
    if "privileged" in out and "best-uniform" in out:
        p, u = out["privileged"]["success"], out["best-uniform"]["success"]
        t["headroom"] = {"privileged": p, "uniform": u,
                         "fraction": {m: headroom_fraction(out[m]["success"], p, u) for m in out
                                      if m not in ("privileged", "best-uniform", "base")}}
    return t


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


def differs_from_paper(config: dict) -> list[list]:
    """[knob, the paper's, this run's] for every EQRL knob of an adaptor's recorded ``config.json`` that differs from
    the appendix's real-robot offline column (``PRESETS["paper-offline-real"]`` over the config's defaults), the preset
    name, the seed and the checkpoint interval aside."""
    import dataclasses

    from eqrl_offline.eqrl.config import build_config

    paper, cfg = dataclasses.asdict(build_config("paper-offline-real")), config.get("eqrl", {})
    skip = ("preset", "seed", "checkpoint_every")
    return [[k, v, cfg[k]] for k, v in paper.items() if k not in skip and k in cfg and json.loads(json.dumps(v)) != cfg[k]]


def band_of(adaptor: Path) -> dict:
    """The NFE band an adaptor trained under (None when its budget was off) and the K/C its bounds can reach."""
    from eqrl_offline.eqrl.config import config_from_dict
    from eqrl_offline.eqrl.policy_io import read_adaptor_config

    cfg = config_from_dict(read_adaptor_config(adaptor)[0], adaptor / "config.json")
    band = [cfg.nfe_lower, cfg.nfe_upper, cfg.nfe_upper_anneal] if cfg.use_budget else None
    return {"band": band, "reachable_nfe": list(cfg.reachable_nfe())}


def verdict(ms: dict) -> dict:
    """The issue's target on one task: EQRL success >= DSRL's at >= 30 % lower Rel. NFE; every ablation below EQRL."""
    e, d = ms["eqrl"], ms["dsrl"]
    return {"target": bool(e["success"] >= d["success"] and e["rel_nfe"] <= 0.7 * d["rel_nfe"]),
            "ablations_below": bool(all(ms[a]["success"] < e["success"] for a in ABLATIONS if a in ms))}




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
    ap.add_argument("--rows", default=",".join(METHODS), help="the rows trained at the preset's cell (comma-separated, "
                                                              "eqrl and dsrl among them)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", dest="overrides",
                    help="a config override for every training run (repeatable), e.g. nfe_upper=0.15")
    ap.add_argument("--uniform", type=Path, default=None, metavar="EVAL_DIR",
                    help="a calibration eval log of fixed:K,C cells: its best cell at EQRL's NFE gives the rows "
                         "best-uniform and dsrl-best-cell")
    ap.add_argument("--privileged", default=None, metavar="METHOD", help="a privileged schedule (phase:...), row privileged")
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
    opts = check_options(ap, a, seeds, [p[0] for p in specs])
    tasks = {}
    dispatch = Dispatcher(a.engine, a.address, a.width, log=Path(a.work) / "runs.jsonl")
    for task, store, sampler, *scores in specs:
        try:
            tasks[task] = task_table(task, store, sampler, seeds, a.steps, a.episodes, a.ckpt_episodes, Path(a.work), dispatch,
                                     not a.fresh, scores[0] if scores else None, opts)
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
        write_report(tasks, verdicts, mean_over_tasks(tasks), best, out_dir, note, significance_over_tasks(tasks), a.name,
                     compute_record(Path(a.work) / "runs.jsonl"))


if __name__ == "__main__":
    from eqrl_offline.quiet import quiet_libraries

    quiet_libraries()
    main()
