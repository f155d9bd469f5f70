"""The analysis of a scores table (``eqrl score --report``): error over (K, C), by chunk position, along an episode.
``report/scores_report.py`` writes it."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import polars as pl

from eqrl_offline.data.store import Store
from eqrl_offline.proxy.metrics import per_step_error
from eqrl_offline.proxy.score import read_meta, read_scores
from eqrl_offline.report.scores_report import write_scores_report


def cell_means(scores: pl.DataFrame) -> pl.DataFrame:
    """Mean normalized squared error per (K, C) cell."""
    return scores.group_by("K", "C").agg(pl.col("mse").mean()).sort("K", "C")


def error_by_position(store: Store, sampler, ks: list[int], rows: np.ndarray, seed: int = 0) -> dict[int, np.ndarray]:
    """Mean per-step error e_h against position h in the chunk, per K (fresh chunks with Gaussian w)."""
    rng = np.random.default_rng(seed)
    win = store.chunk_windows(rows, sampler.horizon)
    std = store.stats("action")["std"].clip(1e-6)
    out = {}
    for k in ks:
        pred = sampler.sample(store.states()[rows], sampler.gaussian_latent(rng, len(rows)), k,
                              store.inputs(rows, sampler.input_spec))
        e = per_step_error(pred, win.actions, std, np.arange(store.action_dim))
        out[k] = np.nanmean(np.where(win.mask, e, np.nan), axis=0)
    return out


def along_episode(scores: pl.DataFrame, episode: int, k: int, c: int) -> pl.DataFrame:
    """Error along time and disagreement across latent draws (std over draws), for one episode at (k, c)."""
    d = scores.filter((pl.col("episode_index") == episode) & (pl.col("K") == k) & (pl.col("C") == c))
    return d.group_by("frame_index").agg(pl.col("mse").mean().alias("err"), pl.col("mse").std().alias("disagree")).sort("frame_index")


def scores_report(scores_path: Path, store: Store, out_dir: Path, sampler=None, name: str | None = None) -> Path:
    """``scores-<name>.md`` and its figures (the position figure only when the sampler is given); the name is the
    store folder's unless given."""
    meta = read_meta(scores_path)
    scores = read_scores(scores_path)
    ks, cs = meta["grid"]["K"], meta["grid"]["C"]
    curves = error_by_position(store, sampler, ks, np.unique(scores["row"].to_numpy())[:256]) if sampler is not None else None
    ep = int(scores["episode_index"].min())
    k_mid, c_mid = ks[len(ks) // 2], cs[len(cs) // 2]
    return write_scores_report(Path(out_dir), name or Path(meta["store"]).name, meta, cell_means(scores), curves,
                               along_episode(scores, ep, k_mid, c_mid), ep, k_mid, c_mid)
