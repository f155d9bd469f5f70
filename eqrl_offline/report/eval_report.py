"""Markdown + JSON + PNG reports of closed-loop evaluations (fixed-schedule table, method comparison)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import polars as pl  # noqa: E402

from eqrl_offline.fsutil import write_json_atomic, write_text_atomic  # noqa: E402
from eqrl_offline.naming import task_slug  # noqa: E402
from eqrl_offline.report.figures import success_grid  # noqa: E402
from eqrl_offline.report.format import delta_abs, delta_pct  # noqa: E402


def _pct(x: float) -> str:
    return f"{100 * x:.0f}%"


def base_schedule_name(task: str, label: str | None = None) -> str:
    """``base-schedule-<task>[-<label>]`` (without the ``-v3`` suffix): one fixed-schedule table per task and sampler."""
    return f"base-schedule-{task_slug(task)}" + (f"-{label}" if label else "")


def base_schedule_report(out_dir: Path, task: str, summary: dict, info: dict, seeds_note: str,
                         label: str | None = None, sampler: str | None = None) -> dict:
    """``base-schedule-<task>[-<label>].md`` + ``.json``: success of the base sampler at every fixed (K, C), Gaussian w."""
    name = base_schedule_name(task, label)
    cells = []
    for method, m in summary.items():
        k, c = (int(v) for v in method.split(":")[1].split(","))
        cells.append({"K": k, "C": c, "success": m["success"], "ci": m["ci"], "episodes": m["episodes"],
                      "rel_nfe": k / c, "mean_length": m["mean_length"], "time_s": m["time_s"],
                      **({"time_s_by_profile": m["time_s_by_profile"]} if "time_s_by_profile" in m else {})})
    first = next(iter(summary.values()), {})
    doc = {"task": task, "cells": cells, "latency_profile": first.get("latency_profile", "measured"),
           "latency_ms_per_nfe": 1000 * info["latency_s_per_nfe"],
           "latency_ms_intercept": 1000 * info["latency_s_intercept"], "sampler_id": info["sampler_id"],
           "seeds": seeds_note}
    if label:
        doc["label"] = label
    if sampler:
        doc["sampler"] = sampler
    ks = sorted({c["K"] for c in cells})
    cs = sorted({c["C"] for c in cells})
    by = {(c["K"], c["C"]): c for c in cells}
    lines = [f"# Fixed-schedule table: {task}" + (f" ({label}: `{sampler}`)" if label else ""), "",
             f"Closed-loop success of the frozen base sampler with Gaussian w at each fixed (K, C); "
             f"{cells[0]['episodes']} episodes per cell on held-out seeds ({seeds_note}).", "",
             "| K \\ C | " + " | ".join(str(c) for c in cs) + " |", "|---|" + "---|" * len(cs)]
    for k in ks:
        row = [f"{_pct(by[(k, c)]['success'])} [{_pct(by[(k, c)]['ci'][0])}, {_pct(by[(k, c)]['ci'][1])}]"
               if (k, c) in by else "—" for c in cs]
        lines.append(f"| **{k}** | " + " | ".join(row) + " |")
    lines += ["", "Amortized NFE of a cell is K / C.", "",
              f"Inference latency at batch 1 on this CPU: {doc['latency_ms_intercept']:.3f} ms + "
              f"{doc['latency_ms_per_nfe']:.3f} ms per NFE.", "", f"![success heatmap]({name}.png)", ""]
    _heatmap(out_dir / f"{name}.png", ks, cs, by, task)
    write_text_atomic(out_dir / f"{name}.md", "\n".join(lines))
    write_json_atomic(out_dir / f"{name}.json", doc)
    return doc


def _heatmap(path: Path, ks, cs, by, task) -> None:
    import numpy as np

    grid = np.array([[by[(k, c)]["success"] if (k, c) in by else np.nan for c in cs] for k in ks])
    fig, ax = plt.subplots(figsize=(5, 4))
    im = success_grid(ax, grid, ks, cs)
    ax.set_xlabel("C (executed actions per query)")
    fig.colorbar(im, label="success")
    ax.set_title(f"base sampler success: {task}")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def method_table(methods: dict, ref: str | None) -> list[str]:
    """The paper's Table 1 / 2a format: success, Rel. NFE, time, with differences against DSRL in parentheses."""
    lines = ["| method | success [95% CI] | Rel. NFE | mean K | mean C | modeled time (s) | inference (s/ep) |",
             "|---|---|---|---|---|---|---|"]
    r = methods.get(ref) if ref else None
    for name, m in methods.items():
        other = r is not None and name != ref
        d_s = delta_abs(m["success"], r["success"]) if other else ""
        d_n = delta_pct(m["rel_nfe"], r["rel_nfe"]) if other else ""
        d_t = delta_pct(m["time_s"], r["time_s"]) if other else ""
        lines.append(f"| {name} | {m['success']:.2f} [{m['ci'][0]:.2f}, {m['ci'][1]:.2f}]{d_s} | {m['rel_nfe']:.3f}{d_n} | "
                     f"{m['mean_K']:.1f} | {m['mean_C']:.1f} | {m['time_s']:.2f}{d_t} | {m['inference_s']:.3f} |")
    return lines


def profile_table(methods: dict) -> list[str]:
    """Modeled episode time (s) of every method under every latency profile (prefix + K · step per query)."""
    names = list(next(iter(methods.values())).get("time_s_by_profile", {}))
    if not names:
        return []
    lines = ["Modeled time (s per episode) under each latency profile (`eqrl_offline/latency.py`: prefix + K · step per "
             "query, synchronous execution):", "", "| method | " + " | ".join(names) + " |", "|---|" + "---|" * len(names)]
    for name, m in methods.items():
        lines.append(f"| {name} | " + " | ".join(f"{m['time_s_by_profile'][p]:.2f}" for p in names) + " |")
    return [*lines, ""]


def frontier_plot(path: Path, methods: dict, fixed_cells: list[dict] | None, task: str) -> None:
    fig, ax = plt.subplots(figsize=(5.5, 4))
    if fixed_cells:
        ax.scatter([c["rel_nfe"] for c in fixed_cells], [c["success"] for c in fixed_cells], c="lightgray",
                   edgecolor="gray", label="fixed (K, C) cells")
        for c in fixed_cells:
            ax.annotate(f"{c['K']},{c['C']}", (c["rel_nfe"], c["success"]), fontsize=6, color="gray")
    for name, m in methods.items():
        ax.errorbar([m["rel_nfe"]], [m["success"]], yerr=[[m["success"] - m["ci"][0]], [m["ci"][1] - m["success"]]],
                    fmt="o", capsize=3, label=name)
    ax.set_xscale("log")
    ax.set_xlabel("amortized NFE ΣK/ΣC (log)")
    ax.set_ylabel("success")
    ax.set_ylim(-0.02, 1.02)
    ax.set_title(f"success vs NFE: {task}")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def timeline_plot(path: Path, queries: pl.DataFrame, method: str, episode: int) -> None:
    q = queries.filter((pl.col("method") == method) & (pl.col("episode") == episode)).sort("t")
    fig, ax = plt.subplots(figsize=(7, 3))
    if q.height:
        t = q["t"].to_numpy()
        ax.step(t, q["K"].to_numpy(), where="post", label="K (steps)")
        ax.step(t, q["C"].to_numpy(), where="post", label="C (chunk)")
        ax2 = ax.twinx()
        ax2.plot(t, q["s"].to_numpy(), "k.--", lw=0.8, label="s(o)")
        ax2.set_ylim(-1.05, 1.05)
        ax2.set_ylabel("s(o)")
    ax.set_xlabel("env step")
    ax.set_title(f"schedule of {method}, episode {episode}")
    ax.legend(loc="upper left", fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def eval_report(out_dir: Path, task: str, methods: dict, queries: pl.DataFrame, ref: str | None,
                fixed_cells: list[dict] | None, timeline_method: str, seeds_note: str) -> dict:
    slug = task_slug(task)
    doc = {"task": task, "episodes": max(m["episodes"] for m in methods.values()),
           "methods": {n: {k: m[k] for k in ("success", "ci", "rel_nfe", "mean_K", "mean_C", "time_s", "episodes",
                                             "inference_s", "mean_length", "latency_profile", "time_s_by_profile",
                                             "inference_s_by_profile") if k in m} for n, m in methods.items()},
           "reference": ref, "seeds": seeds_note}
    frontier_plot(out_dir / f"eval-{slug}-frontier.png", methods, fixed_cells, task)
    ep = int(queries.filter(pl.col("method") == timeline_method)["episode"].min() or 0) if queries.height else 0
    timeline_plot(out_dir / f"eval-{slug}-timeline.png", queries, timeline_method, ep)
    lines = [f"# Closed-loop evaluation: {task}", "",
             f"Held-out seeds: {seeds_note}. Differences in parentheses are against `{ref}`." if ref else f"Held-out seeds: {seeds_note}.",
             "", *method_table(methods, ref), "",
             "Rel. NFE is ΣK/ΣC per episode, averaged over episodes. Modeled time = steps / 80 Hz + Σ query latency "
             f"(profile `{next(iter(methods.values())).get('latency_profile', 'measured')}`; `measured` is this sampler's "
             "batch-1 latency, timed).", "", *profile_table(methods), f"![frontier](eval-{slug}-frontier.png)", "", f"![timeline](eval-{slug}-timeline.png)", ""]
    write_text_atomic(out_dir / f"eval-{slug}.md", "\n".join(lines))
    write_json_atomic(out_dir / f"eval-{slug}.json", doc)
    return doc
