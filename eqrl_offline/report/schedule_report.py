"""Writers of the schedule diagnostics (``analysis/schedule.py`` computes them): markdown, JSON and figures."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import polars as pl  # noqa: E402

from eqrl_offline.fsutil import write_json_atomic, write_text_atomic  # noqa: E402

PHASES = ("approach", "grasp", "transport", "insert")


def decile_figure(path: Path, tables: dict, task: str) -> None:
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 3.6))
    for m, t in tables.items():
        d = t["deciles_q_std"]
        a.plot([r["bin"] for r in d], [r["mean_K"] for r in d], "o-", label=m)
        b.plot([r["bin"] for r in d], [r["mean_C"] for r in d], "o-", label=m)
    a.set_xlabel("q_std decile (easy -> hard)")
    a.set_ylabel("mean K")
    b.set_xlabel("q_std decile (easy -> hard)")
    b.set_ylabel("mean C")
    a.legend(fontsize=7)
    fig.suptitle(f"schedule vs critic difficulty: {task}")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def path_scatter(path: Path, queries: pl.DataFrame, steps: pl.DataFrame, method: str) -> None:
    st = steps.filter(pl.col("method") == method)
    q = queries.filter(pl.col("method") == method)
    fig, ax = plt.subplots(figsize=(5, 4))
    if st.height and q.height:
        j = st.join(q.select("episode", "t", (pl.col("K") / pl.col("C")).alias("nfe")), on=["episode", "t"], how="inner")
        obs = np.array(j["obs"].to_list())
        sc = ax.scatter(obs[:, 0], obs[:, 1], c=j["nfe"].to_numpy(), s=6, cmap="plasma")
        fig.colorbar(sc, label="chosen K / C at the query")
    ax.set_xlabel("end-effector x")
    ax.set_ylabel("end-effector y")
    ax.set_title(f"{method}: where compute is spent")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_report(tables: dict, queries: pl.DataFrame, steps: pl.DataFrame, summary: dict, task: str, source: str,
                 out_dir: Path) -> dict:
    """``schedule-<task>.md/.json`` and its two figures, from the per-method tables of ``analysis.schedule``."""
    out_dir = Path(out_dir)
    decile_figure(out_dir / f"schedule-{task}-deciles.png", tables, task)
    elastic = [m for m in tables if m not in ("base", "base-zero") and not m.startswith(("fixed:", "fixed-zero:"))]
    if elastic:
        path_scatter(out_dir / f"schedule-{task}-path.png", queries, steps, elastic[-1])
    lines = [f"# Schedule diagnostics: {task}", "", f"From `{source}` ({summary['episodes']} held-out episodes per method).", "",
             "| method | queries | Spearman s~K | Spearman s~C |", "|---|---|---|---|"]
    for m, t in tables.items():
        lines.append(f"| {m} | {t['queries']} | {t['correlations']['s_K']:+.2f} | {t['correlations']['s_C']:+.2f} |")
    for m, t in tables.items():
        lines += ["", f"## {m}: per q_std decile", "", "| decile | q_std range | queries | mean K | mean C | ΣK/ΣC | success |",
                  "|---|---|---|---|---|---|---|"]
        for r in t["deciles_q_std"]:
            lines.append(f"| {r['bin']} | [{r['lo']:.4f}, {r['hi']:.4f}] | {r['queries']} | {r['mean_K']:.2f} | "
                         f"{r['mean_C']:.2f} | {r['nfe']:.3f} | {r['success']:.2f} |")
        lines += ["", "| phase | queries | mean K | mean C | ΣK/ΣC | success |", "|---|---|---|---|---|---|"]
        for r in sorted(t["phases"], key=lambda r: PHASES.index(r["phase"]) if r["phase"] in PHASES else 9):
            lines.append(f"| {r['phase']} | {r['queries']} | {r['mean_K']:.2f} | {r['mean_C']:.2f} | {r['nfe']:.3f} | {r['success']:.2f} |")
    lines += ["", f"![deciles](schedule-{task}-deciles.png)", "", f"![path](schedule-{task}-path.png)", ""]
    write_text_atomic(out_dir / f"schedule-{task}.md", "\n".join(lines))
    doc = {"task": summary["task"], "methods": tables}
    write_json_atomic(out_dir / f"schedule-{task}.json", doc)
    return doc


def write_offline_report(t: dict, name: str, adaptor: str, store_path: str, out_dir: Path) -> None:
    """``schedule-offline-<name>.md/.json`` from ``analysis.schedule.offline_schedule_tables``."""
    lines = [f"# Offline schedule diagnostics: {name}", "",
             f"The adaptor `{adaptor}` at each of {t['queries']} scored expert states of `{store_path}`; proxy hardness = std of "
             "the prefix error across latent draws at the base cell (from `eqrl score`).", "",
             f"- Spearman(q_std, proxy hardness) = {t['correlations']['q_std_vs_proxy_hardness']:+.2f} "
             "(do critic difficulty and proxy hardness agree?)",
             f"- Spearman(s, K) = {t['correlations']['s_K']:+.2f}, Spearman(s, C) = {t['correlations']['s_C']:+.2f}", ""]
    if t.get("peer_signals"):
        src = t.get("peer_signals_source", {})
        where = (f"at (K, C) = ({src['k0']}, {src['c0']}), {src['from']}" if src else "at (K0, C0)")
        if src and [src["k0"], src["c0"]] != t.get("base_cell", [src["k0"], src["c0"]]):
            where += f" (not the adaptor's base cell ({t['base_cell'][0]}, {t['base_cell'][1]}), where q_std and the proxy hardness are)"
        lines += [f"The training-free peers' signals at the same states, {where} (`analysis/peer_signals.py`: AAC's "
                  "spread across 4 chunks, DVAC's variance over the last 3 denoising steps, a step classifier's K):", "",
                  "| signal | mean | Spearman vs proxy hardness | Spearman vs q_std |", "|---|---|---|---|"]
        for signal, v in t["peer_signals"].items():
            lines.append(f"| {signal} | {v['mean']:.4g} | {v['vs_proxy_hardness']:+.2f} | {v['vs_q_std']:+.2f} |")
        lines.append("")
    for by in ("proxy_hardness", "q_std"):
        lines += [f"| {by} decile | range | states | mean K | mean C | ΣK/ΣC |", "|---|---|---|---|---|---|"]
        for r in t[f"deciles_{by}"]:
            lines.append(f"| {r['bin']} | [{r['lo']:.4f}, {r['hi']:.4f}] | {r['queries']} | {r['mean_K']:.2f} | {r['mean_C']:.2f} | {r['nfe']:.3f} |")
        lines.append("")
    write_text_atomic(Path(out_dir) / f"schedule-offline-{name}.md", "\n".join(lines))
    write_json_atomic(Path(out_dir) / f"schedule-offline-{name}.json", t)
