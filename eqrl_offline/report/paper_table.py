"""The paper's comparison (Table 1, Figure 6) on our simulator: ``python -m eqrl_offline.report.paper_table``.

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
import subprocess
import sys
from pathlib import Path

import numpy as np

from eqrl_offline.fsutil import write_json_atomic, write_text_atomic
from eqrl_offline.report.eval_report import base_schedule_name
from eqrl_offline.sim.evaluate import wilson_interval

METHODS = ("dsrl", "eqrl", "steps-only", "chunks-only", "budget-only", "matched-nfe-dsrl")
UNTRAINED = ("base", "proxy-fixed")  # fixed schedules, no adaptor: no learning curve
PRESET = {"eqrl": "metaworld"}
PAPER = {"LIBERO-4Tasks": {"DSRL": (0.95, 0.86, 0.500), "EQRL": (0.96, 0.90, 0.303)},
         "ALOHA-Cube": {"DSRL": (0.94, 0.81, 0.200), "EQRL": (1.00, 0.82, 0.160)},
         "real offline (avg of 4)": {"DSRL": (0.813, None, 0.500), "EQRL": (0.838, None, 0.338)}}


def eqrl_cmd(*args: str) -> list[str]:
    return [str(Path(sys.executable).with_name("eqrl")), *args]


def run(cmd: list[str]) -> None:
    print("+", " ".join(cmd), flush=True)
    subprocess.run(cmd, check=True)


def run_parallel(cmds: list[list[str]], width: int = 2) -> None:
    """Run commands two at a time (one per core; each trainer uses one thread)."""
    for i in range(0, len(cmds), width):
        procs = []
        for c in cmds[i:i + width]:
            print("+", " ".join(c), flush=True)
            procs.append(subprocess.Popen(c, stdout=subprocess.DEVNULL))
        for p in procs:
            if p.wait() != 0:
                raise SystemExit(f"failed: {' '.join(p.args)}")


def trained_nfe(adaptor: Path) -> float:
    """The episode NFE the adaptor reached at the end of training (last five logged points)."""
    import polars as pl

    return float(pl.read_parquet(adaptor / "metrics.parquet")["episode_nfe"].drop_nans().tail(5).mean())


def evaluated(out: Path, methods: dict[str, str | None], episodes: int, seed: int) -> dict | None:
    """The methods of an eval log in ``out`` that ran exactly these methods, episodes and seed after every adaptor in it
    was written (for --reuse), else None."""
    path = out / "summary.json"
    written = [(Path(a) / "config.json").stat().st_mtime for a in methods.values() if a and (Path(a) / "config.json").is_file()]
    if not path.is_file() or path.stat().st_mtime < max(written, default=0.0):
        return None
    doc = json.loads(path.read_text())
    same = (set(doc["methods"]) == set(methods) and doc["eval_seeds"] == [seed]
            and all(m["episodes"] == episodes for m in doc["methods"].values()))
    return doc["methods"] if same else None


def evaluate(task: str, sampler: str, methods: dict[str, str | None], episodes: int, seed: int, out: Path,
             reuse: bool = False) -> dict:
    if reuse and (done := evaluated(out, methods, episodes, seed)) is not None:
        print(f"= reusing {out / 'summary.json'}", flush=True)
        return done
    args = ["eval", "--sim", f"metaworld:{task}", "--sampler", sampler, "--episodes", str(episodes), "--seeds", str(seed),
            "--workers", "2", "--out", str(out), "--no-steps", "--reference", "none"]
    for name, path in methods.items():
        args += ["--method", name if path is None else f"{name}={path}"]
    run(eqrl_cmd(*args))
    return json.loads((out / "summary.json").read_text())["methods"]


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
            "auc": float(np.mean(curve)), "curve": curve, "mean_K": f["mean_K"], "mean_C": f["mean_C"], "nfe_curve": nfe_curve}


def proxy_fixed_cell(scores: str, max_nfe: float, variant: str = "best_of_draws_drift") -> tuple[int, int] | None:
    """The fixed (K, C) with K/C ≤ ``max_nfe`` that the offline proxy ranks best (lowest per-cell score of ``variant``,
    the training reward's variant): a schedule chosen from the expert data alone, without simulation."""
    import polars as pl

    from eqrl_offline.proxy.fidelity import cell_scores
    from eqrl_offline.proxy.score import read_scores

    cells = cell_scores(read_scores(scores)).filter(pl.col("K") / pl.col("C") <= max_nfe)
    if cells.height == 0:
        return None
    best = cells.sort(variant, "K", "C").row(0, named=True)
    return int(best["K"]), int(best["C"])


def task_table(task: str, store: str, sampler: str, seeds: list[int], steps: int, episodes: int, ck_episodes: int,
               work: Path, reuse: bool = False, scores: str | None = None) -> dict:
    per_seed: dict[str, list[dict]] = {m: [] for m in ("base", *METHODS)}
    for seed in seeds:
        sdir = work / task / f"seed{seed}"
        todo = [m for m in METHODS if m != "matched-nfe-dsrl" and not (reuse and trained(sdir / m, steps))]
        run_parallel([train_cmd(store, sampler, m, seed, steps, sdir / m, []) for m in todo])
        if not (reuse and trained(sdir / "matched-nfe-dsrl", steps)):
            nfe = trained_nfe(sdir / "eqrl")
            run(train_cmd(store, sampler, "matched-nfe-dsrl", seed, steps, sdir / "matched-nfe-dsrl",
                          ["--set", f"matched_nfe={nfe:.4f}"]))
        ckpts = {}
        for m in METHODS:
            for ck in sorted((sdir / m / "checkpoints").glob("step-*"))[:-1]:
                ckpts[f"{m}@{ck.name}"] = str(ck)
        ck_res = evaluate(task, sampler, ckpts, ck_episodes, seed, sdir / "eval-ckpt", reuse) if ckpts else {}
        final = evaluate(task, sampler, {"base": None, **{m: str(sdir / m) for m in METHODS}}, episodes, seed, sdir / "eval",
                         reuse)
        for m in ("base", *METHODS):
            f = final[m]
            curve = [ck_res[k]["success"] for k in sorted(ck_res) if k.startswith(f"{m}@")] + [f["success"]]
            per_seed[m].append(seed_row(f, curve, training_nfe_curve(sdir / m) if m != "base" else []))
    cell = proxy_fixed_cell(scores, float(np.mean([r["rel_nfe"] for r in per_seed["eqrl"]]))) if scores else None
    if cell is not None:  # the offline proxy's fixed pick at EQRL's closed-loop NFE, on the same held-out episodes
        name = f"fixed:{cell[0]},{cell[1]}"
        per_seed["proxy-fixed"] = []
        for seed in seeds:
            f = evaluate(task, sampler, {name: None}, episodes, seed, work / task / f"seed{seed}" / "eval-proxy-fixed", reuse)[name]
            per_seed["proxy-fixed"].append(seed_row(f, [f["success"]], []))
    out = {}
    for m, rows in per_seed.items():
        succ = int(round(sum(r["success"] * r["n"] for r in rows)))
        n = sum(r["n"] for r in rows)
        out[m] = {"success": succ / n, "ci": list(wilson_interval(succ, n)), "auc": float(np.mean([r["auc"] for r in rows])),
                  "rel_nfe": float(np.mean([r["rel_nfe"] for r in rows])), "time_s": float(np.mean([r["time_s"] for r in rows])),
                  "seeds": len(rows), "episodes": n, "per_seed": rows,
                  "mean_K": float(np.mean([r["mean_K"] for r in rows])), "mean_C": float(np.mean([r["mean_C"] for r in rows]))}
    return {"methods": out, "train_steps": steps, "proxy_fixed_cell": list(cell) if cell else None}


def learning_curves(path: Path, tasks: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(tasks), 2, figsize=(10, 3.2 * len(tasks)), squeeze=False)
    for row, (task, t) in zip(axes, tasks.items(), strict=True):
        steps = t["train_steps"]
        for m, r in t["methods"].items():
            if m in UNTRAINED:
                continue
            curves = np.array([s["curve"] for s in r["per_seed"]])
            xs = np.linspace(steps / curves.shape[1], steps, curves.shape[1])
            row[0].plot(xs, curves.mean(0), "o-", label=m)
        row[0].axhline(t["methods"]["base"]["success"], color="gray", ls=":", label="base (10, 20)")
        if "proxy-fixed" in t["methods"]:
            k, c = t["proxy_fixed_cell"]
            row[0].axhline(t["methods"]["proxy-fixed"]["success"], color="black", ls="--", label=f"proxy-fixed ({k}, {c})")
        row[0].set_title(f"{task}: success vs training steps", fontsize=10)
        row[0].set_xlabel("gradient steps")
        row[0].set_ylim(0, 1.02)
        row[0].legend(fontsize=6)
        for m, r in t["methods"].items():
            if m == "base" or not r["per_seed"][0]["nfe_curve"]:
                continue
            n = min(len(s["nfe_curve"]) for s in r["per_seed"])
            arr = np.array([s["nfe_curve"][:n] for s in r["per_seed"]])
            row[1].plot(arr[0, :, 0], arr[:, :, 1].mean(0), label=f"{m} (closed loop {r['rel_nfe']:.3f})")
        row[1].set_title(f"{task}: episode NFE in training (offline MDP)", fontsize=10)
        row[1].set_xlabel("gradient steps")
        row[1].set_ylabel("ΣK/ΣC")
        row[1].legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


ABLATIONS = ("steps-only", "chunks-only", "budget-only", "matched-nfe-dsrl")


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


def deltas(r: dict, ref: dict) -> tuple[str, str, str]:
    """' (+0.05)', ' (-45.4%)', ' (-12.2%)': success, Rel. NFE and modeled time against the reference (DSRL)."""
    rel = {k: f" ({100 * (r[k] - ref[k]) / ref[k]:+.1f}%)" for k in ("rel_nfe", "time_s")}
    return f" ({r['success'] - ref['success']:+.2f})", rel["rel_nfe"], rel["time_s"]


def method_rows(ms: dict) -> list[str]:
    ref = ms["dsrl"]
    lines = ["| method | final success [95% CI] | success AUC | Rel. NFE | modeled time (s) | mean K / C |",
             "|---|---|---|---|---|---|"]
    for m, r in ms.items():
        ds, dn, dt = deltas(r, ref) if m != "dsrl" else ("", "", "")
        lines.append(f"| {m} | {r['success']:.2f} [{r['ci'][0]:.2f}, {r['ci'][1]:.2f}]{ds} | {r['auc']:.2f} | "
                     f"{r['rel_nfe']:.3f}{dn} | {r['time_s']:.2f}{dt} | {r['mean_K']:.1f} / {r['mean_C']:.1f} |")
    return lines


def write_report(tasks: dict, out_dir: Path, note: str) -> None:
    verdicts = {t: verdict(d["methods"]) for t, d in tasks.items()}
    means = mean_over_tasks(tasks)
    doc = {"tasks": {t: {"methods": {m: {k: v[k] for k in ("success", "ci", "auc", "rel_nfe", "time_s", "seeds", "episodes",
                                                             "mean_K", "mean_C")} for m, v in d["methods"].items()},
                         "train_steps": d["train_steps"], "proxy_fixed_cell": d.get("proxy_fixed_cell"), **verdicts[t]}
                     for t, d in tasks.items()},
           "mean_over_tasks": means, "paper": PAPER}
    lines = ["# The paper's comparison on Meta-World", "", note, ""]
    if len(tasks) > 1:
        ref = means["dsrl"]
        lines += [f"## Mean over the {len(tasks)} tasks", "", "| method | final success | success AUC | Rel. NFE | modeled time (s) |",
                  "|---|---|---|---|---|"]
        for m, r in means.items():
            ds, dn, dt = deltas(r, ref)
            lines.append(f"| {m} | {r['success']:.2f}{ds} | {r['auc']:.2f} | {r['rel_nfe']:.3f}{dn} | {r['time_s']:.2f}{dt} |")
        lines += ["", "| task | target reached | ablations all below EQRL |", "|---|---|---|"]
        lines += [f"| {t} | {'yes' if v['target'] else '**no**'} | {'yes' if v['ablations_below'] else '**no**'} |"
                  for t, v in verdicts.items()]
        lines.append("")
    for task, d in tasks.items():
        ms, v = d["methods"], verdicts[task]
        e, ref = ms["eqrl"], ms["dsrl"]
        lines += [f"## {task}", "", *method_rows(ms)]
        lines += ["", f"Target (EQRL success ≥ DSRL's at ≥ 30 % lower Rel. NFE): **{'reached' if v['target'] else 'not reached'}** "
                  f"(success {e['success']:.2f} vs {ref['success']:.2f}, Rel. NFE {e['rel_nfe']:.3f} vs {ref['rel_nfe']:.3f}). "
                  f"Ablations all below EQRL: **{'yes' if v['ablations_below'] else 'no'}**."]
        above = [f"{a} ({ms[a]['success']:.2f})" for a in ABLATIONS if a in ms and ms[a]["success"] >= e["success"]]
        if above:
            lines.append(f"At or above EQRL's success: {', '.join(above)}.")
        if "proxy-fixed" in ms:
            k, c = d["proxy_fixed_cell"]
            lines.append(f"proxy-fixed is the fixed (K, C) = ({k}, {c}) that the offline proxy ranks best at Rel. NFE ≤ EQRL's, "
                         "chosen from the expert data alone, evaluated on the same held-out episodes.")
        best = best_fixed_cell(out_dir, task, e["rel_nfe"])
        if best is not None:
            doc["tasks"][task]["best_fixed_cell_at_eqrl_nfe"] = best
            lines.append(f"In hindsight, the best fixed cell at Rel. NFE ≤ EQRL's in the "
                         f"[fixed-schedule table]({base_schedule_name(task)}.md) (eval seed 0 only) is "
                         f"(K, C) = ({best['K']}, {best['C']}) at {best['success']:.2f}.")
        lines.append("")
    lines += ["## The paper's numbers (π0, Table 1 and Table 2a)", "", "| setting | method | final success | success AUC | Rel. NFE |",
              "|---|---|---|---|---|"]
    for s, ms in PAPER.items():
        for m, (a, b, c) in ms.items():
            lines.append(f"| {s} | {m} | {a:.2f} | {'' if b is None else f'{b:.2f}'} | {c:.3f} |")
    lines += ["", "## What differs in our setting", "",
              "- the frozen sampler is a 0.7 M-parameter state-based flow-matching MLP (H = 50, full H×A latent), not π0;",
              "- demonstrations come from Meta-World's scripted experts made noisy and multimodal, not humans;",
              "- training is offline on a dataset-replay MDP with the chunk-error proxy as reward (no environment feedback),",
              "  a few thousand gradient steps instead of 500k; evaluation is in simulation only;",
              "- modeled time = steps / 80 Hz + Σ batch-1 query latency of our CPU sampler (ms per NFE), not robot wall-clock;",
              "- one preset (`metaworld`: (k0, c0) = (10, 20), K in [2, 15], C in [5, 40], NFE band [0.25, 0.35 → 0.30],",
              "  λ_cost = 25) tuned on peg-insert-side, used unchanged on the other two tasks;",
              "- fixed-cell successes quoted beside each table come from the fixed-schedule table (eval seed 0, 50 episodes),",
              "  not from the three seeds of the table.",
              "", "![learning curves](paper-learning-curves.png)", ""]
    learning_curves(out_dir / "paper-learning-curves.png", tasks)
    write_text_atomic(out_dir / "paper-table.md", "\n".join(lines))
    write_json_atomic(out_dir / "paper-table.json", doc)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--task", action="append", required=True,
                    help="TASK=STORE=SAMPLER[=SCORES] (repeatable); SCORES: the store's scores table, for the proxy's fixed pick")
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--episodes", type=int, default=50)
    ap.add_argument("--ckpt-episodes", type=int, default=20)
    ap.add_argument("--work", default="runs/paper")
    ap.add_argument("--out-dir", default="reports")
    ap.add_argument("--reuse", action="store_true", help="keep adaptors already trained to --steps and eval logs of the same methods, episodes and seed")
    a = ap.parse_args()
    seeds = [int(s) for s in a.seeds.split(",")]
    tasks = {}
    for spec in a.task:
        parts = spec.split("=")
        if len(parts) not in (3, 4) or not all(parts):
            ap.error(f"--task {spec!r}: expected TASK=STORE=SAMPLER or TASK=STORE=SAMPLER=SCORES")
        task, store, sampler, *scores = parts
        tasks[task] = task_table(task, store, sampler, seeds, a.steps, a.episodes, a.ckpt_episodes, Path(a.work), a.reuse,
                                 scores[0] if scores else None)
        note = (f"Training seeds {seeds}, {a.steps} gradient steps per adaptor, {a.episodes} held-out episodes per seed "
                f"(eval seed index = training seed), checkpoints at {a.steps // 2} and {a.steps} steps "
                f"({a.ckpt_episodes} episodes each for the AUC). Differences in parentheses are against DSRL.")
        write_report(tasks, Path(a.out_dir), note)


if __name__ == "__main__":
    main()
