"""Per-method eval metrics (paper §4) from episode results.

Success with a 95 % Wilson interval, mean episode length, amortized NFE ΣK/ΣC per episode (the paper's Rel. NFE),
mean K and C, inference wall time per episode, and modeled episode time = steps / control rate + Σ query latency
(synchronous execution, as on a robot), where the query latency is the sampler's measured batch-1 latency at that K.
"""

from __future__ import annotations

import numpy as np

from eqrl_offline.sim.elastic_loop import EpisodeResult
from eqrl_offline.stats import relative_pct, wilson_interval


def summarize(results: list[EpisodeResult], fps: float, ref: dict | None = None) -> dict:
    """One method's metrics; with ``ref`` (the reference method's), the differences against it."""
    n = len(results)
    succ = sum(r.success for r in results)
    rel = [r.sum_k / r.sum_c for r in results if r.sum_c > 0]
    ks = [q["K"] for r in results for q in r.queries]
    cs = [q["C"] for r in results for q in r.queries]
    infer = [sum(q["latency_s"] for q in r.queries) for r in results]
    modeled = [r.length / fps + t for r, t in zip(results, infer, strict=True)]
    out = {
        "episodes": n,
        "success": succ / max(n, 1),
        "ci": list(wilson_interval(succ, n)),
        "mean_length": float(np.mean([r.length for r in results])) if n else 0.0,
        "rel_nfe": float(np.mean(rel)) if rel else 0.0,
        "mean_K": float(np.mean(ks)) if ks else 0.0,
        "mean_C": float(np.mean(cs)) if cs else 0.0,
        "inference_s": float(np.mean(infer)) if n else 0.0,
        "time_s": float(np.mean(modeled)) if n else 0.0,
        "failures": {r.episode: r.failure for r in results if r.failure},
    }
    if ref:
        out["d_success"] = out["success"] - ref["success"]
        out["d_rel_nfe_pct"] = relative_pct(out["rel_nfe"], ref["rel_nfe"])
        out["d_time_pct"] = relative_pct(out["time_s"], ref["time_s"])
    return out


def summarize_methods(results: dict[str, list[EpisodeResult]], fps: float, reference: str | None) -> tuple[dict, str | None]:
    """Every method's metrics, with differences against ``reference`` when it was evaluated (else none)."""
    ref = reference if reference in results else None
    ref_m = summarize(results[ref], fps) if ref else None
    return {n: summarize(r, fps, ref_m if n != ref else None) for n, r in results.items()}, ref
