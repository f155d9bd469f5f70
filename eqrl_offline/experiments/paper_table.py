"""The paper's comparison (Table 1, Figure 6) on our simulator: ``python -m eqrl_offline.experiments.paper_table``.

For each task and training seed: train DSRL, EQRL and the ablations (same command, other presets) with
checkpoints along training; evaluate every checkpoint closed loop (success AUC = mean success over
checkpoints, as the area under the learning curve normalized by its length) and the final adaptor on 50
held-out episodes of eval seed index = training seed. matched-NFE DSRL takes the episode NFE that EQRL reached
at the end of its training (same seed, offline) as its fixed schedule. The fixed-schedule base is evaluated on the same seeds,
and so is proxy-fixed (given the task's scores table): the fixed (K, C) that the offline proxy ranks best at K/C ≤ EQRL's
closed-loop Rel. NFE — what a user gets by picking the schedule from the expert data instead of learning an adaptor.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from eqrl_offline.eqrl.policy_io import adaptor_digest
from eqrl_offline.experiments.runner import Dispatcher, RunFailed
from eqrl_offline.report.eval_report import base_schedule_name
from eqrl_offline.report.paper_table import ABLATIONS, write_report
from eqrl_offline.stats import wilson_interval

METHODS = ("dsrl", "eqrl", "steps-only", "chunks-only", "budget-only", "matched-nfe-dsrl")
PRESET = {"eqrl": "metaworld"}


def eqrl_cmd(*args: str) -> list[str]:
    return [str(Path(sys.executable).with_name("eqrl")), *args]


def trained_nfe(adaptor: Path) -> float:
    """The episode NFE the adaptor reached at the end of training (last five logged points)."""
    import polars as pl

    return float(pl.read_parquet(adaptor / "metrics.parquet")["episode_nfe"].drop_nans().tail(5).mean())


def evaluated(out: Path, methods: dict[str, str | None], episodes: int, seed: int) -> dict | None:
    """The methods of an eval log in ``out`` that ran exactly these methods, episodes and seed, on the adaptors as they
    are now (the weights' digests recorded in the log), else None (for --reuse)."""
    path = out / "summary.json"
    if not path.is_file():
        return None
    doc = json.loads(path.read_text())
    same = (set(doc["methods"]) == set(methods) and doc["eval_seeds"] == [seed]
            and all(m["episodes"] == episodes for m in doc["methods"].values()))
    recorded = doc.get("info", {}).get("adaptors", {})
    current = {n: adaptor_digest(a) for n, a in methods.items() if a}
    return doc["methods"] if same and recorded == current else None


def eval_cmd(task: str, sampler: str, methods: dict[str, str | None], episodes: int, seed: int, out: Path) -> list[str]:
    args = ["eval", "--sim", f"metaworld:{task}", "--sampler", sampler, "--episodes", str(episodes), "--seeds", str(seed),
            "--workers", "2", "--out", str(out), "--no-steps", "--reference", "none", "--force", "--allow-partial"]
    for name, path in methods.items():
        args += ["--method", name if path is None else f"{name}={path}"]
    return eqrl_cmd(*args)


def evaluate_all(jobs: list[tuple], dispatch: Dispatcher, reuse: bool) -> list[dict]:
    """Run the eval jobs ``(task, sampler, methods, episodes, seed, out)`` not already in their folder (each an
    ``eqrl eval --workers 2``, so 2 CPUs a run); returns every job's methods summary, in order."""
    todo = [j for j in jobs if not (reuse and evaluated(j[5], j[2], j[3], j[4]) is not None)]
    for j in jobs:
        if j not in todo:
            print(f"= reusing {j[5] / 'summary.json'}", flush=True)
    dispatch([eval_cmd(*j) for j in todo], num_cpus=2)
    return [json.loads((j[5] / "summary.json").read_text())["methods"] for j in jobs]


def train_cmd(store: str, sampler: str, method: str, seed: int, steps: int, out: Path, extra: list[str]) -> list[str]:
    return eqrl_cmd("train-offline", store, "--sampler", sampler, "--preset", PRESET.get(method, method), "--steps", str(steps),
                    "--seed", str(seed), "--out", str(out), "--force", "--set", f"checkpoint_every={steps // 2}", *extra)


def training_nfe_curve(adaptor: Path) -> list[list[float]]:
    """[step, episode NFE] pairs from an adaptor's training log."""
    import polars as pl

    m = pl.read_parquet(adaptor / "metrics.parquet").select("step", "episode_nfe").drop_nans()
    return m.rows()


def trained(adaptor: Path, steps: int) -> bool:
    """An adaptor folder whose run reached ``steps`` (so --reuse can skip training it again)."""
    cfg = adaptor / "config.json"
    return cfg.is_file() and json.loads(cfg.read_text()).get("step") == steps


def seed_row(f: dict, curve: list[float], nfe_curve: list) -> dict:
    return {"success": f["success"], "n": f["episodes"], "rel_nfe": f["rel_nfe"], "time_s": f["time_s"],
            "time_s_by_profile": f.get("time_s_by_profile", {}),
            "auc": float(np.mean(curve)), "curve": curve, "mean_K": f["mean_K"], "mean_C": f["mean_C"], "nfe_curve": nfe_curve}


def profile_means(rows: list[dict]) -> dict[str, float]:
    """Mean modeled time per latency profile over the seeds' rows, for the profiles every row has (an eval log
    older than the profiles has none)."""
    common = set.intersection(*(set(r.get("time_s_by_profile", {})) for r in rows)) if rows else set()
    return {p: float(np.mean([r["time_s_by_profile"][p] for r in rows])) for p in sorted(common)}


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


def task_table(task: str, store: str, sampler: str, seeds: list[int], steps: int, episodes: int, ck_episodes: int,
               work: Path, dispatch: Dispatcher, reuse: bool = True, scores: str | None = None) -> dict:
    """One task's rows. The runs go out in waves of independent runs (``dispatch``): every seed's adaptors; then
    matched-NFE DSRL, which needs EQRL's training NFE; then the evals of every seed; then proxy-fixed, which needs
    EQRL's closed-loop NFE. Runs already done (adaptors trained to ``steps``, evals of the same adaptors) are skipped."""
    sdirs = {seed: work / task / f"seed{seed}" for seed in seeds}
    dispatch([train_cmd(store, sampler, m, seed, steps, sdirs[seed] / m, []) for seed in seeds for m in METHODS
              if m != "matched-nfe-dsrl" and not (reuse and trained(sdirs[seed] / m, steps))])
    dispatch([train_cmd(store, sampler, "matched-nfe-dsrl", seed, steps, sdirs[seed] / "matched-nfe-dsrl",
                        ["--set", f"matched_nfe={trained_nfe(sdirs[seed] / 'eqrl'):.4f}"])
              for seed in seeds if not (reuse and trained(sdirs[seed] / "matched-nfe-dsrl", steps))])
    jobs, ck_names = [], {}
    for seed in seeds:
        ckpts = {f"{m}@{ck.name}": str(ck) for m in METHODS for ck in sorted((sdirs[seed] / m / "checkpoints").glob("step-*"))[:-1]}
        ck_names[seed] = bool(ckpts)
        if ckpts:
            jobs.append((task, sampler, ckpts, ck_episodes, seed, sdirs[seed] / "eval-ckpt"))
        jobs.append((task, sampler, {"base": None, **{m: str(sdirs[seed] / m) for m in METHODS}}, episodes, seed,
                     sdirs[seed] / "eval"))
    results = iter(evaluate_all(jobs, dispatch, reuse))
    per_seed: dict[str, list[dict]] = {m: [] for m in ("base", *METHODS)}
    for seed in seeds:
        ck_res = next(results) if ck_names[seed] else {}
        final = next(results)
        for m in ("base", *METHODS):
            f = final[m]
            curve = [ck_res[k]["success"] for k in sorted(ck_res) if k.startswith(f"{m}@")] + [f["success"]]
            per_seed[m].append(seed_row(f, curve, training_nfe_curve(sdirs[seed] / m) if m != "base" else []))
    cell = proxy_fixed_cell(scores, float(np.mean([r["rel_nfe"] for r in per_seed["eqrl"]]))) if scores else None
    if cell is not None:  # the offline proxy's fixed pick at EQRL's closed-loop NFE, on the same held-out episodes
        name = f"fixed:{cell[0]},{cell[1]}"
        fixed = evaluate_all([(task, sampler, {name: None}, episodes, seed, sdirs[seed] / "eval-proxy-fixed") for seed in seeds],
                             dispatch, reuse)
        per_seed["proxy-fixed"] = [seed_row(f[name], [f[name]["success"]], []) for f in fixed]
    out = {}
    for m, rows in per_seed.items():
        succ = int(round(sum(r["success"] * r["n"] for r in rows)))
        n = sum(r["n"] for r in rows)
        out[m] = {"success": succ / n, "ci": list(wilson_interval(succ, n)), "auc": float(np.mean([r["auc"] for r in rows])),
                  "rel_nfe": float(np.mean([r["rel_nfe"] for r in rows])), "time_s": float(np.mean([r["time_s"] for r in rows])),
                  "time_s_by_profile": profile_means(rows), "seeds": len(rows), "episodes": n, "per_seed": rows,
                  "mean_K": float(np.mean([r["mean_K"] for r in rows])), "mean_C": float(np.mean([r["mean_C"] for r in rows]))}
    return {"methods": out, "train_steps": steps, "proxy_fixed_cell": list(cell) if cell else None}


def verdict(ms: dict) -> dict:
    """The issue's target on one task: EQRL success >= DSRL's at >= 30 % lower Rel. NFE; every ablation below EQRL."""
    e, d = ms["eqrl"], ms["dsrl"]
    return {"target": bool(e["success"] >= d["success"] and e["rel_nfe"] <= 0.7 * d["rel_nfe"]),
            "ablations_below": bool(all(ms[a]["success"] < e["success"] for a in ABLATIONS if a in ms))}


def best_fixed_cell(out_dir: Path, task: str, max_nfe: float) -> dict | None:
    """The fixed (K, C) with K/C ≤ ``max_nfe`` of best closed-loop success in the task's fixed-schedule table: a cell
    chosen in hindsight, from simulation (contrast: ``proxy_fixed_cell``, chosen offline)."""
    path = out_dir / f"{base_schedule_name(task)}.json"
    cells = [c for c in json.loads(path.read_text())["cells"] if c["rel_nfe"] <= max_nfe] if path.is_file() else []
    return max(cells, key=lambda c: (c["success"], -c["rel_nfe"])) if cells else None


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
    ap.add_argument("--fresh", action="store_true", help="redo every run (default: skip adaptors already trained to --steps "
                                                          "and eval logs of the same adaptors, methods, episodes and seed)")
    ap.add_argument("--reuse", action="store_true", help=argparse.SUPPRESS)  # the default now; kept for old scripts
    ap.add_argument("--engine", choices=("local", "ray"), default="local", help="runs as local processes or as Ray tasks")
    ap.add_argument("--address", default=None, help="ray: an existing cluster (the work folder on shared storage)")
    ap.add_argument("--width", type=int, default=2, help="local: runs at a time; ray without --address: CPUs of the local Ray")
    a = ap.parse_args()
    if a.width < 1:
        ap.error(f"--width {a.width}: expected >= 1")
    if a.address and a.engine != "ray":
        ap.error("--address is for --engine ray")
    try:
        seeds = [int(s) for s in a.seeds.split(",")]
    except ValueError:
        ap.error(f"--seeds {a.seeds!r}: expected integers like 0,1,2")
    specs = []
    for spec in a.task:  # every spec checked before any run
        parts = spec.split("=")
        if len(parts) not in (3, 4) or not all(parts):
            ap.error(f"--task {spec!r}: expected TASK=STORE=SAMPLER or TASK=STORE=SAMPLER=SCORES")
        specs.append(parts)
    tasks = {}
    dispatch = Dispatcher(a.engine, a.address, a.width)
    for task, store, sampler, *scores in specs:
        try:
            tasks[task] = task_table(task, store, sampler, seeds, a.steps, a.episodes, a.ckpt_episodes, Path(a.work), dispatch,
                                     not a.fresh, scores[0] if scores else None)
        except RunFailed as e:
            raise SystemExit(f"paper_table: {e}") from None
        print(f"{task}: {len(dispatch.records)} runs so far, {dispatch.runs_per_h():.0f} runs/h ({a.engine})", flush=True)
        note = (f"Training seeds {seeds}, {a.steps} gradient steps per adaptor, {a.episodes} held-out episodes per seed "
                f"(eval seed index = training seed), checkpoints at {a.steps // 2} and {a.steps} steps "
                f"({a.ckpt_episodes} episodes each for the AUC). Differences in parentheses are against DSRL.")
        out_dir = Path(a.report_dir)
        verdicts = {t: verdict(d["methods"]) for t, d in tasks.items()}
        best = {t: best_fixed_cell(out_dir, t, d["methods"]["eqrl"]["rel_nfe"]) for t, d in tasks.items()}
        write_report(tasks, verdicts, mean_over_tasks(tasks), best, out_dir, note)


if __name__ == "__main__":
    from eqrl_offline.quiet import quiet_libraries

    quiet_libraries()
    main()
