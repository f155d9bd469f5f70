"""Per-method eval metrics (paper §4) from episode results.

Success with a 95 % Wilson interval, mean episode length, amortized NFE ΣK/ΣC per episode (the paper's Rel. NFE),
mean K and C, inference time per episode, and modeled episode time = steps / control rate + Σ query latency
(synchronous execution, as on a robot). The query latency is the sampler's measured batch-1 latency at that K
(``measured``), or prefix + K · step under a latency profile (``eqrl_offline/latency.py``); every summary carries the
time under each profile (``time_s_by_profile``, ``inference_s_by_profile``), and ``time_s`` is the chosen one's.
"""

from __future__ import annotations

import numpy as np

from eqrl_offline.latency import MEASURED, LatencyProfile
from eqrl_offline.sim.elastic_loop import EpisodeResult
from eqrl_offline.stats import relative_pct, wilson_interval


def inference_seconds(results: list[EpisodeResult], profile: LatencyProfile | None) -> list[float]:
    """Σ_queries latency(K_j) per episode: the logged (measured) latency, or prefix + NFE · step of ``profile`` (NFE =
    K, or N·K for a method that samples N chunks in one batch)."""
    if profile is None:
        return [sum(q["latency_s"] for q in r.queries) for r in results]
    return [sum(profile.query_s(q.get("nfe", q["K"])) for q in r.queries) for r in results]


def summarize(results: list[EpisodeResult], fps: float, ref: dict | None = None,
              profiles: dict[str, LatencyProfile] | None = None, headline: str = MEASURED) -> dict:
    """One method's metrics; with ``ref`` (the reference method's), the differences against it. ``profiles`` are
    the latency profiles to report besides ``measured``; ``headline`` names the one ``time_s`` is given in."""
    n = len(results)
    succ = sum(r.success for r in results)
    rel = [r.sum_nfe / r.sum_c for r in results if r.sum_c > 0]  # every NFE spent (N·K for multi-sample methods)
    ks = [q["K"] for r in results for q in r.queries]
    cs = [q["C"] for r in results for q in r.queries]
    by_profile = {MEASURED: inference_seconds(results, None)}
    for name, prof in (profiles or {}).items():
        if name != MEASURED:
            by_profile[name] = inference_seconds(results, prof)
    if headline not in by_profile:
        raise ValueError(f"latency profile {headline!r} is not among {sorted(by_profile)}")
    time_by = {name: float(np.mean([r.length / fps + t for r, t in zip(results, inf, strict=True)])) if n else 0.0
               for name, inf in by_profile.items()}
    infer_by = {name: float(np.mean(inf)) if n else 0.0 for name, inf in by_profile.items()}
    out = {
        "episodes": n,
        "success": succ / max(n, 1),
        "ci": list(wilson_interval(succ, n)),
        "mean_length": float(np.mean([r.length for r in results])) if n else 0.0,
        "rel_nfe": float(np.mean(rel)) if rel else 0.0,
        "mean_K": float(np.mean(ks)) if ks else 0.0,
        "mean_C": float(np.mean(cs)) if cs else 0.0,
        "inference_s": infer_by[headline],
        "time_s": time_by[headline],
        "latency_profile": headline,
        "time_s_by_profile": time_by,
        "inference_s_by_profile": infer_by,
        "failures": {r.episode: r.failure for r in results if r.failure},
    }
    if ref:
        out["d_success"] = out["success"] - ref["success"]
        out["d_rel_nfe_pct"] = relative_pct(out["rel_nfe"], ref["rel_nfe"])
        out["d_time_pct"] = relative_pct(out["time_s"], ref["time_s"])
    return out


def summarize_methods(results: dict[str, list[EpisodeResult]], fps: float, reference: str | None,
                      profiles: dict[str, LatencyProfile] | None = None, headline: str = MEASURED) -> tuple[dict, str | None]:
    """Every method's metrics, with differences against ``reference`` when it was evaluated (else none)."""
    ref = reference if reference in results else None
    ref_m = summarize(results[ref], fps, profiles=profiles, headline=headline) if ref else None
    return {n: summarize(r, fps, ref_m if n != ref else None, profiles, headline) for n, r in results.items()}, ref
