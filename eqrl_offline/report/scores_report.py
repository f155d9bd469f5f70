"""``eqrl score --report``: the analysis report of a scores table (polars + matplotlib)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import polars as pl  # noqa: E402

from eqrl_offline.data.store import Store  # noqa: E402
from eqrl_offline.fsutil import write_text_atomic  # noqa: E402
from eqrl_offline.proxy.metrics import per_step_error  # noqa: E402
from eqrl_offline.proxy.score import read_meta, read_scores  # noqa: E402


def heatmap(path: Path, scores: pl.DataFrame) -> pl.DataFrame:
    cells = scores.group_by("K", "C").agg(pl.col("mse").mean()).sort("K", "C")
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
    return cells


def error_by_position(path: Path, store: Store, sampler, ks: list[int], rows: np.ndarray, seed: int = 0) -> None:
    """Mean per-step error e_h against position h in the chunk, one line per K."""
    rng = np.random.default_rng(seed)
    win = store.chunk_windows(rows, sampler.horizon)
    std = store.stats("action")["std"].clip(1e-6)
    fig, ax = plt.subplots(figsize=(6, 3.5))
    for k in ks:
        pred = sampler.sample(store.states()[rows], sampler.gaussian_latent(rng, len(rows)), k)
        e = per_step_error(pred, win.actions, std, np.arange(store.action_dim))
        m = np.where(win.mask, e, np.nan)
        ax.plot(np.nanmean(m, axis=0), label=f"K={k}")
    ax.set_xlabel("position h in the chunk")
    ax.set_ylabel("e_h")
    ax.legend(fontsize=7)
    ax.set_title("error against position in the chunk")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def per_episode_plot(path: Path, scores: pl.DataFrame, episode: int, k: int, c: int) -> None:
    """Error along time and disagreement across latent draws (std over draws), for one episode."""
    d = scores.filter((pl.col("episode_index") == episode) & (pl.col("K") == k) & (pl.col("C") == c))
    agg = d.group_by("frame_index").agg(pl.col("mse").mean().alias("err"), pl.col("mse").std().alias("disagree")).sort("frame_index")
    fig, ax = plt.subplots(figsize=(7, 3))
    ax.plot(agg["frame_index"], agg["err"], label=f"mean error (K={k}, C={c})")
    ax.plot(agg["frame_index"], agg["disagree"], label="std across latent draws")
    ax.set_xlabel("frame")
    ax.set_title(f"episode {episode}: which states are hard")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def scores_report(scores_path: Path, store: Store, out_dir: Path, sampler=None) -> Path:
    meta = read_meta(scores_path)
    scores = read_scores(scores_path)
    name = Path(meta["store"]).name
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    cells = heatmap(out_dir / f"scores-{name}-heatmap.png", scores)
    ks = meta["grid"]["K"]
    if sampler is not None:
        rows = np.unique(scores["row"].to_numpy())[:256]
        error_by_position(out_dir / f"scores-{name}-position.png", store, sampler, ks, rows)
    ep = int(scores["episode_index"].min())
    k_mid = ks[len(ks) // 2]
    c_mid = meta["grid"]["C"][len(meta["grid"]["C"]) // 2]
    per_episode_plot(out_dir / f"scores-{name}-episode.png", scores, ep, k_mid, c_mid)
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
