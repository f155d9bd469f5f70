"""Statistics shared by eval, the reports and the experiment drivers (no project imports)."""

from __future__ import annotations

import math


def wilson_interval(successes: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """95 % Wilson score interval for a binomial proportion; it always holds successes / n (no rounding past it).

        centre = (p + z²/2n) / (1 + z²/n),  half = z √(p(1−p)/n + z²/4n²) / (1 + z²/n)
    """
    if n == 0:
        return (0.0, 1.0)
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return (max(0.0, min(p, centre - half)), min(1.0, max(p, centre + half)))


def relative_pct(value: float, ref: float) -> float:
    """100 · (value − ref) / ref, the "(−45.4 %)" of every table; 0 when ref is 0."""
    return 100.0 * (value - ref) / ref if ref else 0.0


def fisher_p(a_succ: int, a_n: int, b_succ: int, b_n: int) -> float:
    """Two-sided Fisher exact p-value of two success counts, table [[a_succ, a_n − a_succ], [b_succ, b_n − b_succ]]."""
    from scipy.stats import fisher_exact

    return float(fisher_exact([[a_succ, a_n - a_succ], [b_succ, b_n - b_succ]]).pvalue)


def seed_bootstrap_diff_ci(a: list[tuple[int, int]], b: list[tuple[int, int]], iters: int = 10_000,
                           seed: int = 0) -> tuple[float, float]:
    """95 % percentile CI of pooled success(a) − success(b), resampling seeds with replacement (paired: seed i of a
    and of b ran the same held-out episodes). ``a``, ``b``: per seed (successes, episodes)."""
    import numpy as np

    if len(a) != len(b) or not a:
        raise ValueError(f"paired seeds expected, got {len(a)} and {len(b)}")
    sa, na = np.array(a, dtype=float).T
    sb, nb = np.array(b, dtype=float).T
    idx = np.random.default_rng(seed).integers(0, len(a), size=(iters, len(a)))
    diff = sa[idx].sum(1) / na[idx].sum(1) - sb[idx].sum(1) / nb[idx].sum(1)
    lo, hi = np.percentile(diff, [2.5, 97.5])
    return float(lo), float(hi)


def cmh_test(strata: list[tuple[int, int, int, int]]) -> dict:
    """Cochran–Mantel–Haenszel test of one common odds ratio = 1 over strata (tasks), each (a_succ, a_n, b_succ, b_n):

        χ²_MH = (|Σ_k (a_k − E a_k)| − ½)² / Σ_k Var a_k,   E a_k = n1_k m1_k / T_k,
        Var a_k = n1_k n2_k m1_k m2_k / (T_k² (T_k − 1)),   OR_MH = Σ a_k d_k / T_k  /  Σ b_k c_k / T_k
    (a_k, b_k the successes and failures of a; c_k, d_k those of b; m1_k, m2_k all successes and failures; p from χ²₁)."""
    from scipy.stats import chi2

    dev = var = num = den = 0.0
    for a_s, a_n, b_s, b_n in strata:
        t = a_n + b_n
        if t < 2:
            continue
        m1 = a_s + b_s
        m2 = t - m1
        dev += a_s - a_n * m1 / t
        var += a_n * b_n * m1 * m2 / (t * t * (t - 1))
        num += a_s * (b_n - b_s) / t
        den += (a_n - a_s) * b_s / t
    if var == 0:
        return {"statistic": 0.0, "p_value": 1.0, "odds_ratio": None}
    stat = max(abs(dev) - 0.5, 0.0) ** 2 / var
    return {"statistic": float(stat), "p_value": float(chi2.sf(stat, 1)), "odds_ratio": (num / den) if den else None}


def verdict(p_value: float, diff: float, alpha: float = 0.05) -> str:
    """"better" or "worse" (the sign of ``diff``) only at p < alpha; "within noise" otherwise."""
    if p_value < alpha and diff != 0:
        return "better" if diff > 0 else "worse"
    return "within noise"
