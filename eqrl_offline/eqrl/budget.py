"""Episode-level NFE budget (paper §3.4): ρ̄_ep = ΣK/ΣC, band costs -> P_ep -> b_ep = −λ_cost P_ep / N_ep.

Sign convention (paper): positive P_ep is a compute cost, negative P_ep a saving bonus.
    upper_t     = nfe_upper + (nfe_upper_anneal − nfe_upper)·min(1, progress)      (the annealed upper band)
    over-budget : ρ > upper_t + debt  ->  P += (ρ − upper_t − debt) / upper_t                 (any episode)
    under-use   : success and ρ < lower  ->  P += w_under (lower − ρ) / lower
    saving      : success and lower ≤ ρ ≤ upper_t + debt  ->  P −= w_saving
Reward of query j (of N_ep):  R_j = b_ep + 1[j = N_ep]·1[success]·bonus.
"""

from __future__ import annotations

import numpy as np

from eqrl_offline.eqrl.config import EQRLConfig


def episode_nfe(ks: np.ndarray, cs: np.ndarray) -> float:
    """ρ̄_ep = Σ_j K_j / Σ_j C_j over the episode's queries (requested C, as the paper)."""
    return float(np.sum(ks)) / max(float(np.sum(cs)), 1e-9)


def upper_band(cfg: EQRLConfig, progress: float) -> float:
    """The upper band, annealed linearly from nfe_upper to nfe_upper_anneal as progress goes 0 -> 1."""
    p = min(max(progress, 0.0), 1.0)
    return cfg.nfe_upper + (cfg.nfe_upper_anneal - cfg.nfe_upper) * p


def band_cost(rho: float, success: bool, cfg: EQRLConfig, progress: float) -> float:
    """P_ep for an episode of amortized NFE ρ (see the module docstring)."""
    if not cfg.use_budget:
        return 0.0
    upper = upper_band(cfg, progress)
    p = 0.0
    if rho > upper + cfg.budget_debt_tolerance:
        p += (rho - upper - cfg.budget_debt_tolerance) / upper
    elif success and rho < cfg.nfe_lower:
        p += cfg.nfe_under_weight * (cfg.nfe_lower - rho) / cfg.nfe_lower
    elif success:
        p -= cfg.nfe_saving_weight
    return p


def budget_rewards(ks: np.ndarray, cs: np.ndarray, success: bool, cfg: EQRLConfig, progress: float) -> np.ndarray:
    """R_j = b_ep + 1[j = N_ep]·1[success]·bonus for every query j of one episode."""
    n = len(ks)
    if n == 0:
        return np.zeros(0)
    b_ep = -cfg.lambda_cost * band_cost(episode_nfe(ks, cs), success, cfg, progress) / n
    r = np.full(n, b_ep)
    if success:
        r[-1] += cfg.success_bonus
    return r
