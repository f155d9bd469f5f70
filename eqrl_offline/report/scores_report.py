"""Writers of the scores analysis (``analysis/scores.py`` computes it): markdown and figures."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import polars as pl  # noqa: E402

from eqrl_offline.fsutil import write_text_atomic  # noqa: E402


def heatmap(path: Path, cells: pl.DataFrame) -> None:
    ks, cs = sorted(cells["K"].unique().to_list()), sorted(cells["C"].unique().to_list())
    grid = cells.pivot(on="C", index="K", values="mse").sort("K").select([str(c) for c in cs]).to_numpy()
    fig, ax = plt.subplots(figsize=(5.5, 4))
    im = ax.imshow(grid, origin="lower", aspect="auto", cmap="magma_r")
    ax.set_xticks(range(len(cs)), [str(c) for c in cs])
    ax.set_yticks(range(len(ks)), [str(k) for k in ks])
    ax.set_xlabel("C (executed prefix)")
    ax.set_ylabel("K (denoising steps)")
    fig.colorbar(im, label="mean normalized squared error")
    ax.set_title("chunk error vs expert over (K, C)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def position_figure(path: Path, curves: dict[int, np.ndarray]) -> None:
    fig, ax = plt.subplots(figsize=(6, 3.5))
    for k, curve in curves.items():
        ax.plot(curve, label=f"K={k}")
    ax.set_xlabel("position h in the chunk")
    ax.set_ylabel("e_h")
    ax.legend(fontsize=7)
    ax.set_title("error against position in the chunk")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def episode_figure(path: Path, agg: pl.DataFrame, episode: int, k: int, c: int) -> None:
    fig, ax = plt.subplots(figsize=(7, 3))
    ax.plot(agg["frame_index"], agg["err"], label=f"mean error (K={k}, C={c})")
    ax.plot(agg["frame_index"], agg["disagree"], label="std across latent draws")
    ax.set_xlabel("frame")
    ax.set_title(f"episode {episode}: which states are hard")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_scores_report(out_dir: Path, name: str, meta: dict, cells: pl.DataFrame, curves: dict | None, agg: pl.DataFrame,
                        episode: int, k: int, c: int) -> Path:
    """``scores-<name>.md`` with the (K, C) table and its heatmap, position and episode figures."""
    out_dir.mkdir(parents=True, exist_ok=True)
    heatmap(out_dir / f"scores-{name}-heatmap.png", cells)
    if curves is not None:
        position_figure(out_dir / f"scores-{name}-position.png", curves)
    episode_figure(out_dir / f"scores-{name}-episode.png", agg, episode, k, c)
    best = cells.sort("mse").head(1).to_dicts()[0]
    pivot = cells.pivot(on="C", index="K", values="mse").sort("K")
    lines = [f"# Scores: {name}", "",
             f"Sampler `{meta['sampler_id']}`, {meta['query_states']} query states (stride {meta['config']['stride']}), "
             f"{meta['config']['seeds']} latent draws ({meta['config']['latent']}), {meta['rows']} rows, "
             f"{meta['chunks_per_s']:.0f} chunks/s.", "",
             "Mean normalized squared error against the expert (rows K, columns C):", "",
             "| K | " + " | ".join(c for c in pivot.columns if c != "K") + " |", "|---" * len(pivot.columns) + "|"]
    for r in pivot.to_dicts():
        lines.append(f"| {r['K']} | " + " | ".join(f"{r[c]:.3f}" for c in pivot.columns if c != "K") + " |")
    lines += ["", f"Lowest error at K={best['K']}, C={best['C']} ({best['mse']:.3f}). With noisy demonstrations the "
              "lowest error against the one expert sample sits at small K (mode averaging): see proxy-fidelity-<task>.md for "
              "how well each variant predicts closed-loop success.", "",
              f"![heatmap](scores-{name}-heatmap.png)", "", f"![position](scores-{name}-position.png)", "",
              f"![episode](scores-{name}-episode.png)", ""]
    path = out_dir / f"scores-{name}.md"
    write_text_atomic(path, "\n".join(lines))
    return path
