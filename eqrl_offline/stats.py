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


def seed_rates(per_seed: list[tuple[int, int]]) -> list[float]:
    """Each training seed's success rate, successes / episodes: the unit of replication of a seed-level test."""
    return [s / n for s, n in per_seed if n > 0]


def seed_permutation_p(a: list[float], b: list[float], max_exact: int = 200_000, draws: int = 20_000,
                       seed: int = 0) -> float:
    """Two-sided permutation test of mean(a) − mean(b) over the seeds' labels (``a``, ``b``: one value per training
    seed, e.g. :func:`seed_rates`):

        p = #{splits π : |mean_π(a) − mean_π(b)| ≥ |mean(a) − mean(b)|} / #splits

    over all C(n_a + n_b, n_a) splits when there are at most ``max_exact`` of them, else (1 + #hits) / (1 + draws)
    over ``draws`` random splits (seeded). It is exact under the null that the seeds of both rows come from one
    distribution, whatever that distribution's between-seed spread, and it never pools episodes across seeds. With few
    seeds its p cannot be small: see :func:`smallest_seed_p`."""
    import itertools

    import numpy as np

    x = np.concatenate([np.asarray(a, float), np.asarray(b, float)])
    na, n = len(a), len(a) + len(b)
    if na == 0 or na == n:
        raise ValueError(f"a seed-level test needs seeds in both rows, got {len(a)} and {len(b)}")
    observed = abs(x[:na].mean() - x[na:].mean())
    total = x.sum()
    if math.comb(n, na) <= max_exact:
        sums = np.array([x[list(c)].sum() for c in itertools.combinations(range(n), na)])
        diffs = np.abs(sums / na - (total - sums) / (n - na))
        return float(np.mean(diffs >= observed - 1e-12))
    rng = np.random.default_rng(seed)
    idx = np.argsort(rng.random((draws, n)), axis=1)[:, :na]
    sums = x[idx].sum(1)
    diffs = np.abs(sums / na - (total - sums) / (n - na))
    return float((1 + np.sum(diffs >= observed - 1e-12)) / (1 + draws))


def smallest_seed_p(n_a: int, n_b: int) -> float:
    """The smallest two-sided p :func:`seed_permutation_p` can return for n_a and n_b seeds: 2 / C(n_a + n_b, n_a)
    when n_a = n_b (the observed split and its mirror are equally extreme), else 1 / C(n_a + n_b, n_a). 0.10 for 3
    against 3, so no 3-seed table can reach p < 0.05; 1/35 ≈ 0.029 for 3 against 4."""
    return min(1.0, (2.0 if n_a == n_b else 1.0) / math.comb(n_a + n_b, n_a))


def holm(p_values: dict[str, float]) -> dict[str, float]:
    """Holm's step-down adjustment over the rows compared (family-wise error ≤ α):

        p̃_(i) = max_{j ≤ i} min(1, (m − j + 1) · p_(j)),   p_(1) ≤ … ≤ p_(m)
    """
    order = sorted(p_values, key=p_values.get)
    m, running, out = len(order), 0.0, {}
    for j, key in enumerate(order):
        running = max(running, min(1.0, (m - j) * p_values[key]))
        out[key] = running
    return out


def min_detectable_effect(n_a: int, n_b: int, sd: float, alpha: float = 0.05, power: float = 0.8) -> float:
    """The smallest difference of mean seed success a two-sided seed-level test detects with ``power``, by the
    normal approximation with the seeds' standard deviation ``sd`` (between-seed spread and binomial noise together):

        MDE = (z_{1−α/2} + z_{power}) · sd · √(1/n_a + 1/n_b)

    ``inf`` when even the most extreme split cannot reach α (:func:`smallest_seed_p`)."""
    from scipy.stats import norm

    if smallest_seed_p(n_a, n_b) >= alpha:
        return math.inf
    return float((norm.ppf(1 - alpha / 2) + norm.ppf(power)) * sd * math.sqrt(1 / n_a + 1 / n_b))


def seed_level_verdict(a: list[tuple[int, int]], b: list[tuple[int, int]], alpha: float = 0.05) -> dict:
    """Row a against row b at the seed level: per-seed rates, their means and difference, the permutation p, the
    smallest p these seed counts allow, the MDE at 80 % power (from the pooled seed spread, at least the binomial
    one), and "better" / "worse" / "within noise"."""
    import numpy as np

    ra, rb = seed_rates(a), seed_rates(b)
    diff = float(np.mean(ra) - np.mean(rb))
    p = seed_permutation_p(ra, rb)
    squares = float(np.sum((np.asarray(ra) - np.mean(ra)) ** 2) + np.sum((np.asarray(rb) - np.mean(rb)) ** 2))
    spread = math.sqrt(squares / (len(ra) + len(rb) - 2)) if len(ra) + len(rb) > 2 else 0.0  # pooled within-row sd
    episodes = np.mean([n for _, n in a + b])
    binomial = math.sqrt(0.25 / episodes)  # the largest binomial sd of one seed's rate, at p = 0.5
    return {"a_per_seed": ra, "b_per_seed": rb, "diff": diff, "p_value": p, "test": "seed permutation",
            "smallest_p": smallest_seed_p(len(ra), len(rb)),
            "mde_80": min_detectable_effect(len(ra), len(rb), max(spread, binomial), alpha),
            "verdict": verdict(p, diff, alpha)}


def welch_p(a: list[float], b: list[float]) -> float:
    """Two-sided Welch t-test of equal means, t = (ā − b̄) / sqrt(s_a²/n_a + s_b²/n_b); 1 when both samples are
    constant and equal, 0 when constant and different."""
    import numpy as np
    from scipy import stats

    if np.std(a) == 0 and np.std(b) == 0:
        return 1.0 if np.mean(a) == np.mean(b) else 0.0
    return float(stats.ttest_ind(a, b, equal_var=False).pvalue)
