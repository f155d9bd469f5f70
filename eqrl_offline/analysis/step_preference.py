"""Does the offline training reward want more denoising steps, and does that depend on the state?

From a scores table (``eqrl score``: chunks at every (K, C) against the expert, several latent draws per state), at
C = C0, per scored state o, with the per-query proxy reward of the offline MDP (paper Eq. for R_proxy, in
``proxy/metrics.query_reward``) and with the best of the draws (what a steering adaptor can reach):

    gain(o)      = E_w[R(o, K0, C0)] − E_w[R(o, K_few, C0)]          (mean over latent draws)
    gain_best(o) = max_w R(o, K0, C0) − max_w R(o, K_few, C0)          (best draw)

A testbed is useful for allocation only when the sign of that gain depends on o: some states want K0, others K_few.
Reported: the fraction of states with gain > 0, and the Spearman correlation of the gain with the proxy hardness
(the spread over draws of the K0 chunk's error, ``analysis/schedule.proxy_hardness``).
"""

from __future__ import annotations

import numpy as np
import polars as pl
from scipy.stats import spearmanr

from eqrl_offline.errors import EqrlError
from eqrl_offline.proxy.metrics import ProxyConfig, query_reward


def state_gains(scores: pl.DataFrame, k_few: int, k0: int, c0: int, horizon: int, proxy: ProxyConfig) -> pl.DataFrame:
    """Per state row: mean-draw and best-draw reward gain of K0 over K_few at C0, and the proxy hardness."""
    have = set(zip(scores["K"].to_list(), scores["C"].to_list(), strict=True))
    for k in (k_few, k0):
        if (k, c0) not in have:
            raise EqrlError("scores", f"no (K={k}, C={c0}) rows; score with --k including {k} and --c including {c0}")
    d = scores.filter((pl.col("C") == c0) & pl.col("K").is_in([k_few, k0]))
    r = query_reward(d["sum"].to_numpy(), horizon, proxy, np.nan_to_num(d["drift"].to_numpy()))
    d = d.with_columns(pl.Series("reward", r))
    per = d.group_by("row", "K").agg(pl.col("reward").mean().alias("mean_r"), pl.col("reward").max().alias("best_r"),
                                     pl.col("mse").std().alias("hardness"))
    hi = per.filter(pl.col("K") == k0).select("row", "mean_r", "best_r", "hardness")
    lo = per.filter(pl.col("K") == k_few).select("row", pl.col("mean_r").alias("mean_few"), pl.col("best_r").alias("best_few"))
    return hi.join(lo, on="row").select(
        "row", (pl.col("mean_r") - pl.col("mean_few")).alias("gain"), (pl.col("best_r") - pl.col("best_few")).alias("gain_best"),
        pl.col("hardness").alias("proxy_hardness")).sort("row")


def best_k_counts(scores: pl.DataFrame, c0: int) -> dict[int, int]:
    """How many states each K is the best of (lowest mean-draw executed error at C0)."""
    per = scores.filter(pl.col("C") == c0).group_by("row", "K").agg(pl.col("mse").mean().alias("m"))
    best = per.sort("m").group_by("row").first()
    return {int(k): int(n) for k, n in best.group_by("K").len().sort("K").iter_rows()}


def step_preference(scores: pl.DataFrame, k_few: int, k0: int, c0: int, horizon: int, proxy: ProxyConfig) -> dict:
    g = state_gains(scores, k_few, k0, c0, horizon, proxy)

    def rho(col: str) -> float:
        x, y = g[col].to_numpy(), g["proxy_hardness"].to_numpy()
        ok = ~(np.isnan(x) | np.isnan(y))
        v = spearmanr(x[ok], y[ok]).statistic if ok.sum() > 2 else float("nan")
        return float(0.0 if np.isnan(v) else v)

    return {"k_few": k_few, "k0": k0, "c0": c0, "states": g.height,
            "frac_more_steps_better": float((g["gain"] > 0).mean()),
            "frac_more_steps_better_best_draw": float((g["gain_best"] > 0).mean()),
            "spearman_gain_vs_proxy_hardness": rho("gain"),
            "spearman_gain_best_vs_proxy_hardness": rho("gain_best"),
            "best_k_states": best_k_counts(scores, c0)}
