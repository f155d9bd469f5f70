"""``eqrl recommend``: the fixed (K, C) that the offline proxy ranks best under an NFE or time budget, the simplest
training-free schedule and the direct answer to "which n_action_steps and how many denoising steps?".

    score(K, C) = mean over query states o of min over latent draws of (mse_C + drift_C / C)
                  (``best_of_draws_drift`` of ``proxy/fidelity.py``, the variant that ranks the fixed cells like
                  closed-loop success on the shipped tasks)
    feasible    K / C ≤ max_nfe  and  (prefix + K · step) / C ≤ max_ms   (inference per executed action)
    pick        argmin score over the feasible cells (ties: fewer steps, then shorter chunks)

The pick's stability is the fraction of bootstrap resamples of the query states in which it stays the argmin.
"""

from __future__ import annotations

import numpy as np
import polars as pl

from eqrl_offline.errors import EqrlError
from eqrl_offline.latency import LatencyProfile
from eqrl_offline.proxy.fidelity import cell_scores, state_scores

VARIANT = "best_of_draws_drift"
# Spearman of −score(K, C) against closed-loop success over the fixed cells (reports/proxy-fidelity-<name>.json,
# variant best_of_draws_drift); tests/test_recommend.py checks these against the committed reports.
SHIPPED_FIDELITY = {
    "peg-insert-side": 0.892, "assembly": 0.886, "pick-out-of-hole": 0.903,
    "reach-wall-strict-full": 0.865, "push-wall-strict-full": 0.966, "pick-place-wall-strict-full": 0.787,
    "reach-wall-strict-tiled": 0.639, "push-wall-strict-tiled": 0.550, "pick-place-wall-strict-tiled": 0.894,
}


def with_costs(cells: pl.DataFrame, profile: LatencyProfile | None) -> pl.DataFrame:
    """Add ``rel_nfe`` = K / C and, under ``profile``, ``ms_per_action`` = (prefix + K · step) / C."""
    prefix_ms, step_ms = (1000 * profile.prefix_s, 1000 * profile.step_s) if profile else (0.0, 0.0)
    return cells.with_columns((pl.col("K") / pl.col("C")).alias("rel_nfe"),
                              ((prefix_ms + pl.col("K") * step_ms) / pl.col("C")).alias("ms_per_action"))


def check_budget(cells: pl.DataFrame, max_nfe: float | None, max_ms: float | None, profile: LatencyProfile | None,
                 where: str = "scores") -> None:
    """Refuse a budget that none of ``cells`` (with their costs) meets, naming the budget that fails."""
    which = "scored" if where == "scores" else where
    if max_nfe is not None and cells["rel_nfe"].min() > max_nfe + 1e-12:
        raise EqrlError("--max-nfe", f"no {which} (K, C) cell fits the budget K/C <= {max_nfe:g}: it is below the cheapest "
                                     f"cell of the {where} (K/C = {cells['rel_nfe'].min():.3f})")
    if max_ms is not None and cells["ms_per_action"].min() > max_ms + 1e-12:
        under = f" under {profile.name}" if profile else ""
        raise EqrlError("--max-ms", f"no {which} (K, C) cell fits the budget {max_ms:g} ms per action: it is below the cheapest "
                                    f"cell of the {where}{under} ({cells['ms_per_action'].min():.3f} ms)")


def within_budget(cells: pl.DataFrame, max_nfe: float | None, max_ms: float | None) -> pl.DataFrame:
    """The cells with K / C ≤ ``max_nfe`` and ms per executed action ≤ ``max_ms``."""
    if max_nfe is not None:
        cells = cells.filter(pl.col("rel_nfe") <= max_nfe + 1e-12)
    if max_ms is not None:
        cells = cells.filter(pl.col("ms_per_action") <= max_ms + 1e-12)
    return cells


def ranked(scores: pl.DataFrame, max_nfe: float | None = None, profile: LatencyProfile | None = None,
           max_ms: float | None = None, variant: str = VARIANT) -> pl.DataFrame:
    """The feasible cells, best first (lowest ``variant`` score; ties: fewer steps, then shorter chunks)."""
    return rank(with_costs(cell_scores(scores), profile), max_nfe, max_ms, variant)


def rank(cells: pl.DataFrame, max_nfe: float | None, max_ms: float | None, variant: str = VARIANT) -> pl.DataFrame:
    """``cells`` (with their costs) within the budget, best first."""
    return within_budget(cells, max_nfe, max_ms).sort(variant, "K", "C")


def pick_stability(scores: pl.DataFrame, cells: list[tuple[int, int]], variant: str = VARIANT, boot: int = 200,
                   seed: int = 0) -> float:
    """Fraction of bootstrap resamples of the query states in which the first of ``cells`` has the lowest mean score
    among ``cells``."""
    if len(cells) < 2:
        return 1.0
    per = state_scores(scores).select("row", "K", "C", variant)
    keys = [f"{k},{c}" for k, c in cells]
    wide = (per.with_columns(pl.format("{},{}", "K", "C").alias("cell")).filter(pl.col("cell").is_in(keys))
            .pivot(on="cell", index="row", values=variant).drop_nulls())
    m = wide.select(keys).to_numpy()
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, len(m), size=(boot, len(m)))
    means = m[idx].mean(axis=1)  # (boot, cells)
    return float(np.mean(np.argmin(means, axis=1) == 0))


def recommend(scores: pl.DataFrame, max_nfe: float | None = None, profile: LatencyProfile | None = None,
              max_ms: float | None = None, top: int = 3, boot: int = 200, seed: int = 0) -> dict:
    """The recommended cell, its runners-up, the proxy's margin and the pick's stability over states (against every
    feasible cell)."""
    cells = with_costs(cell_scores(scores), profile)
    check_budget(cells, max_nfe, max_ms, profile)
    rows = rank(cells, max_nfe, max_ms)
    if rows.height == 0:
        raise EqrlError("--max-nfe", f"no scored (K, C) cell fits K/C <= {max_nfe:g} and {max_ms:g} ms per action at once")

    def cell(r: dict) -> dict:
        return {"K": int(r["K"]), "C": int(r["C"]), "score": float(r[VARIANT]), "rel_nfe": float(r["rel_nfe"]),
                "ms_per_action": float(r["ms_per_action"])}

    best = [cell(r) for r in rows.head(top + 1).iter_rows(named=True)]
    margin = (best[1]["score"] - best[0]["score"]) / best[0]["score"] if len(best) > 1 and best[0]["score"] > 0 else None
    return {
        "recommended": best[0], "runners_up": best[1:], "margin": margin,
        "stability": pick_stability(scores, [(int(r["K"]), int(r["C"])) for r in rows.iter_rows(named=True)],
                                    boot=boot, seed=seed),
        "variant": VARIANT, "feasible_cells": rows.height, "cells": cells.height,
        "budget": {"max_nfe": max_nfe, "max_ms_per_action": max_ms,
                   "latency_profile": profile.name if profile else None},
        "query_states": int(scores["row"].n_unique()), "draws": int(scores["seed"].n_unique()) if "seed" in scores.columns else None,
        "fidelity_on_shipped_tasks": SHIPPED_FIDELITY,
    }


def recommend_for_store(store_path, sampler_path, scores_path=None, max_nfe: float | None = None,
                        profile: str | LatencyProfile = "measured", max_ms: float | None = None, draws: int = 4,
                        stride: int = 20, seed: int = 0, device: str = "cpu", raw_units: bool = False,
                        grid: tuple[tuple[int, ...], tuple[int, ...]] = ((1, 2, 3, 5, 10, 15), (5, 10, 20, 40))) -> dict:
    """Score the store with the sampler (or read ``scores_path``, which must be of this store and sampler) and
    recommend a cell. ``profile`` ``measured`` times the sampler here (batch-1 latency a + b · K)."""
    import tempfile
    from pathlib import Path

    from eqrl_offline.data import Store
    from eqrl_offline.proxy.score import ScoreConfig, read_meta, read_scores, score
    from eqrl_offline.sampler import load_sampler
    from eqrl_offline.sim.evaluate import calibrate_latency

    st = Store(store_path)
    smp = load_sampler(sampler_path, device=device, raw_units=raw_units)
    if isinstance(profile, str):
        a, b = calibrate_latency(smp)
        profile = LatencyProfile("measured", a, b, "this sampler, timed at batch 1")
    if scores_path is not None:
        meta = read_meta(Path(scores_path))
        if meta.get("store_fingerprint") != st.fingerprint:
            raise EqrlError(scores_path, f"was scored on another store ({meta.get('store')}), not {st.path}")
        if meta.get("sampler_id") != smp.sampler_id:
            raise EqrlError(scores_path, f"was scored with sampler {meta.get('sampler_id')}, not {smp.sampler_id}")
        table = read_scores(Path(scores_path))
    else:
        ks, cs = grid
        cs = [c for c in cs if c <= smp.horizon] or [smp.horizon]
        # the budget is checked against the grid before any scoring
        check_budget(with_costs(pl.DataFrame({"K": [k for k in ks for _ in cs], "C": [c for _ in ks for c in cs]}), profile),
                     max_nfe, max_ms, profile, where="grid")
        cfg = ScoreConfig(ks=list(ks), cs=cs, seeds=draws, stride=stride, seed=seed)
        with tempfile.TemporaryDirectory(prefix="eqrl-recommend-") as tmp:
            out = Path(tmp) / "scores.parquet"
            score(st, smp, out, cfg)
            table = read_scores(out)
    doc = recommend(table, max_nfe=max_nfe, profile=profile, max_ms=max_ms, seed=seed)
    doc.update(store=str(st.path), sampler_id=smp.sampler_id, scores=str(scores_path) if scores_path else None,
               latency={"profile": profile.name, "prefix_ms": 1000 * profile.prefix_s, "step_ms": 1000 * profile.step_s})
    return doc
