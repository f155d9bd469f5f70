"""Compute sensitivity per state (ground truth from ``sim/branching.py``), what the adaptor's signals say about it, and
the oracle allocator: the upper bound of what allocating compute per query can give on a task.

With p_b(o) the success rate when query j at state o runs branch b and the base schedule follows:

    Δ_K(o) = p_{K_max, C0}(o) − p_{K_min, C0}(o)       (how much success the steps of this query carry)
    Δ_C(o) = p_{K0, C_min}(o) − p_{K0, C_max}(o)       (how much re-planning sooner after this query buys)

A difficulty signal tracks the ground truth when Spearman(q_std, Δ_K) > 0 (and the same for s and EQRL's chosen K);
EQRL's chunk tracks it when Spearman(C_EQRL, Δ_C) < 0 (shorter chunks where re-planning pays).

Oracle allocator at an NFE budget ν (amortized NFE = ΣK / ΣC over the states' queries): per state the branch b_i that
maximizes Σ_i p_{b_i}(o_i) subject to Σ_i (K_{b_i} − ν·C_{b_i}) ≤ 0, by the Lagrangian b_i = argmax_b p_b(o_i) −
λ·(K_b − ν·C_b) with λ ≥ 0 the smallest that meets the budget (bisection; ties go to the base branch). Its success is
the mean of the chosen p: the one-query-deviation value of knowing each state's sensitivity. Chosen and scored on the
same rollouts, that mean is biased up (the argmax of noisy estimates); :func:`oracle_crossfit` chooses on one half of
each branch's rollouts and scores on the other, then swaps, which is the figure to quote.
"""

from __future__ import annotations

import numpy as np
from scipy.stats import spearmanr

from eqrl_offline.errors import EqrlError


def spearman_test(x, y) -> tuple[float | None, float | None]:
    """Spearman's ρ and its two-sided p-value; (None, None) when either side is constant or fewer than 3 states are
    finite."""
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    ok = np.isfinite(x) & np.isfinite(y)
    if ok.sum() < 3 or np.ptp(x[ok]) == 0 or np.ptp(y[ok]) == 0:
        return None, None
    r = spearmanr(x[ok], y[ok])
    return float(r.statistic), float(r.pvalue)


def spearman(x, y) -> float | None:
    """Spearman's ρ (None when undefined)."""
    return spearman_test(x, y)[0]


def sensitivities(p: np.ndarray, branches: tuple[str, ...]) -> dict[str, np.ndarray]:
    """Δ_K and Δ_C per state from p[state, branch]."""
    i = {b: n for n, b in enumerate(branches)}
    return {"k": p[:, i["k_max"]] - p[:, i["k_min"]], "c": p[:, i["c_min"]] - p[:, i["c_max"]],
            "k_cut": p[:, i["base"]] - p[:, i["k_min"]], "k_more": p[:, i["k_max"]] - p[:, i["base"]]}


def amortized_nfe(k: np.ndarray, c: np.ndarray) -> float:
    """ΣK / ΣC."""
    return float(np.sum(k) / np.sum(c))


def oracle(p: np.ndarray, cells: list[tuple[int, int]], budget: float, base: int, iters: int = 60) -> dict:
    """The oracle allocator at amortized NFE ≤ ``budget`` (``cells[b]`` = (K, C) of branch b, ``base`` the base
    branch's index): its choice per state, success and NFE."""
    if budget <= 0:
        raise EqrlError("--nfe", f"an NFE budget must be > 0, got {budget}")
    k = np.array([c[0] for c in cells], dtype=float)
    c = np.array([c[1] for c in cells], dtype=float)
    cost = k - budget * c  # Σ cost ≤ 0  ⟺  ΣK / ΣC ≤ budget

    def choose(lam: float) -> np.ndarray:
        v = p - lam * cost[None, :]
        v[:, base] += 1e-9  # ties go to the base branch
        return np.argmax(v, axis=1)

    def spent(b: np.ndarray) -> float:
        return float(cost[b].sum())

    lo, hi = 0.0, 1.0
    if spent(choose(lo)) > 0:
        while spent(choose(hi)) > 0 and hi < 1e6:
            hi *= 2
        for _ in range(iters):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if spent(choose(mid)) > 0 else (lo, mid)
        lam = hi
        b = choose(hi)
        # many states flip together at the critical λ (p moves in steps of 1/rollouts): move the states where the
        # cheaper-λ choice differs to it one at a time, best gain per cost first, while the budget holds
        up = choose(lo)
        idx = np.flatnonzero(up != b)
        gain = p[idx, up[idx]] - p[idx, b[idx]]
        extra = cost[up[idx]] - cost[b[idx]]
        for i in idx[np.argsort(-gain / np.maximum(extra, 1e-12))]:
            trial = b.copy()
            trial[i] = up[i]
            if p[i, up[i]] > p[i, b[i]] and spent(trial) <= 1e-9:
                b = trial
    else:
        lam = lo
        b = choose(lam)
    feasible = spent(b) <= 1e-9
    return {"success": float(p[np.arange(len(p)), b].mean()), "nfe": amortized_nfe(k[b], c[b]), "feasible": feasible,
            "branch_counts": np.bincount(b, minlength=len(cells)).tolist(), "lambda": lam, "choice": b}


def best_uniform(p: np.ndarray, cells: list[tuple[int, int]], budget: float, names: tuple[str, ...]) -> dict | None:
    """The best single branch used at every state within the NFE budget: a uniform cut, for comparison."""
    ok = [b for b, (k, c) in enumerate(cells) if k / c <= budget + 1e-12]
    if not ok:
        return None
    b = max(ok, key=lambda j: (p[:, j].mean(), -cells[j][0] / cells[j][1]))
    return {"branch": names[b], "K": cells[b][0], "C": cells[b][1], "success": float(p[:, b].mean()),
            "nfe": cells[b][0] / cells[b][1]}


def oracle_crossfit(outcomes: np.ndarray, cells: list[tuple[int, int]], budget: float, base: int) -> dict:
    """The oracle chosen on one half of the rollouts (outcomes[state, branch, rollout]) and scored on the other,
    averaged over the two ways round: an unbiased estimate of what knowing each state's p is worth."""
    r = outcomes.shape[2]
    if r < 2:
        raise EqrlError("--rollouts", f"the cross-fitted oracle needs at least 2 rollouts per branch, got {r}")
    k = np.array([c[0] for c in cells], dtype=float)
    c = np.array([c[1] for c in cells], dtype=float)
    halves = (outcomes[:, :, : r // 2].mean(2), outcomes[:, :, r // 2:].mean(2))
    runs = []
    for fit, score in (halves, halves[::-1]):
        b = oracle(fit, cells, budget, base)["choice"]
        runs.append((float(score[np.arange(len(score)), b].mean()), amortized_nfe(k[b], c[b])))
    return {"success": float(np.mean([s for s, _ in runs])), "nfe": float(np.mean([n for _, n in runs]))}
