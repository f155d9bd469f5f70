"""``frontier-<task>.md/.json/.png``: fixed cells, training-free peers and adaptors on one success–NFE frontier
(``analysis/frontier.py`` computes)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from eqrl_offline.fsutil import write_json_atomic, write_text_atomic
from eqrl_offline.report.figures import success_grid

MARK = {"fixed": ("o", "gray"), "peer": ("s", "tab:orange"), "adaptor": ("*", "tab:blue")}


def plot(path: Path, doc: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, grid_ax) = plt.subplots(1, 2, figsize=(13, 4.8), gridspec_kw={"width_ratios": [7, 6]})
    for kind, (m, c) in MARK.items():
        pts = [p for p in doc["points"] if p["kind"] == kind]
        if pts:
            ax.scatter([p["nfe"] for p in pts], [p["success"] for p in pts], marker=m, color=c, s=60 if m == "*" else 30,
                       label=kind)
    for p in doc["points"]:
        if p["kind"] != "fixed" or p["on_frontier"]:
            ax.annotate(p["name"], (p["nfe"], p["success"]), fontsize=6, xytext=(3, 3), textcoords="offset points")
    front = sorted((p for p in doc["points"] if p["on_frontier"]), key=lambda p: p["nfe"])
    ax.plot([p["nfe"] for p in front], [p["success"] for p in front], "k--", lw=0.8, label="frontier")
    ax.set_xscale("log")
    ax.set_xlabel("amortized NFE per executed action (ΣNFE / ΣC; log)")
    ax.set_ylabel("closed-loop success")
    ax.set_ylim(-0.02, 1.02)
    ax.set_title(f"{doc['task']}: success vs compute", fontsize=10)
    ax.legend(fontsize=7)
    grid_panel(grid_ax, doc)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def grid_positions(values: list[float], axis: list[int]) -> np.ndarray:
    """Where a mean K (or C) falls on the fixed-schedule grid's index axis: log-linear between the grid's values."""
    return np.interp(np.log(values), np.log(axis), np.arange(len(axis)))


def grid_panel(ax, doc: dict) -> None:
    """The fixed-schedule table's success heatmap (the base-schedule report's figure) with every peer and adaptor
    placed at its mean (K, C) over the queries of its episodes, coloured by its own success on the same scale."""
    import numpy as np

    fixed = [p for p in doc["points"] if p["kind"] == "fixed" and p.get("mean_K") is not None]
    if not fixed:
        ax.set_axis_off()
        return
    ks, cs = sorted({int(p["mean_K"]) for p in fixed}), sorted({int(p["mean_C"]) for p in fixed})
    grid = np.full((len(ks), len(cs)), np.nan)
    for p in fixed:
        grid[ks.index(int(p["mean_K"])), cs.index(int(p["mean_C"]))] = p["success"]
    im = success_grid(ax, grid, ks, cs, values=False, aspect="auto")
    others = [p for p in doc["points"] if p["kind"] != "fixed" and p.get("mean_K") and p.get("mean_C")]
    if others:
        x = grid_positions([p["mean_C"] for p in others], cs)
        y = grid_positions([p["mean_K"] for p in others], ks)
        for (xi, yi, p) in zip(x, y, others, strict=True):
            m, _ = MARK[p["kind"]]
            ax.scatter([xi], [yi], c=[p["success"]], cmap="viridis", vmin=0, vmax=1, marker=m, s=90 if m == "*" else 45,
                       edgecolors="white", linewidths=0.8)
            ax.annotate(f"{p['name']} {p['success']:.2f}", (xi, yi), fontsize=5, color="white", xytext=(3, -6),
                        textcoords="offset points")
    ax.set_xlabel("C (executed actions per query; peers and adaptors at their mean)")
    ax.set_title("fixed-schedule success, with the peers (squares) and adaptors (stars)", fontsize=9)
    ax.figure.colorbar(im, ax=ax, label="success")


def write_frontier(out_dir: Path, name: str, doc: dict) -> Path:
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    lines = [f"# Success–NFE frontier: {doc['task']}", "",
             f"Closed-loop success on the same held-out episodes (eval seeds {doc['seeds']}) of the fixed cells of "
             f"`{doc['table']}`, the training-free peers and the adaptors of {', '.join(f'`{e}`' for e in doc['evals'])}. "
             "NFE counts everything a method spends per executed action (BID and AAC draw N chunks: N·K per query; DVAC reads the "
             "K denoising steps of its one chunk and classifier-steps picks K per query, so both spend K). "
             "Against the best fixed cell at no more NFE: two-sided Fisher exact p; 'better' / 'worse' only at p < 0.05.", "",
             "| method | kind | NFE | success [95% CI] | on the frontier | best fixed cell at ≤ its NFE | vs that cell |",
             "|---|---|---|---|---|---|---|"]
    for p in doc["points"]:
        v = p.get("vs_best_fixed_at_nfe")
        cell = f"{v['cell']} ({v['success']:.2f})" if v else ""
        vs = f"{v['diff']:+.2f}, p = {v['p_value']:.3f}: {v['verdict']}" if v else ""
        lines.append(f"| {p['name']} | {p['kind']} | {p['nfe']:.3f} | {p['success']:.2f} [{p['ci'][0]:.2f}, {p['ci'][1]:.2f}] | "
                     f"{'yes' if p['on_frontier'] else ''} | {cell} | {vs} |")
    lines += ["", f"![frontier]({name}.png)", "", "Right: the fixed-schedule table's success heatmap, with each peer and adaptor "
              "at its mean (K, C) over its queries (K per sample: BID and AAC spend N times it), coloured by its own success.", ""]
    plot(out_dir / f"{name}.png", doc)
    write_json_atomic(out_dir / f"{name}.json", doc)
    path = out_dir / f"{name}.md"
    write_text_atomic(path, "\n".join(lines))
    return path
