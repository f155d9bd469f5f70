"""The offline reward proxy (paper §5: "compare the accuracy of chunks generated with different K and C
against expert actions"). Everything train-offline needs from the proxy is defined here, once.

Notation: a generated chunk Â ∈ R^{H×A}, the expert chunk A* from the same frame, its validity mask
m_h (False past the episode's end), the dataset's per-dimension action std σ. Continuous dimensions D_c
and discrete dimensions D_d (a gripper, say) are scored separately.

    per-step error    e_h = (1/|D_c|) Σ_{a∈D_c} ((Â_{h,a} − A*_{h,a}) / σ_a)²
    prefix metrics    for C:  mse_C = (1/n_C) Σ_{h<C, m_h} e_h,  sum_C = Σ_{h<C, m_h} e_h,
                              last_C = e_{min(C, n)−1},  n_C = Σ_{h<C} m_h
    discrete error    for each d ∈ D_d: mismatch_h = 1[sign(Â_{h,d} − θ_d) ≠ sign(A*_{h,d} − θ_d)], θ_d the
                      dimension's midrange; reported as the mean over the prefix.

    drift             drift_C = mean_a (Σ_{h<C, m_h} (Â_{h,a} − A*_{h,a}) / σ_a)²   (open-loop state drift)

Query reward (executed prefix L = min(C, frames left)):
    R_proxy = −λ_proxy · (sum_L + β_drift · drift_L) / H     (β_drift = 0: the episode's return is −λ/H Σ_t e_t)
Episode success proxy:
    success_proxy = 1[ (Σ_j sum_{L_j}) / (Σ_j L_j) ≤ θ_succ ]
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class ProxyConfig:
    """λ_proxy (scale of the per-query reward), θ_succ (success threshold on the episode's mean error)."""

    reward_scale: float = 1.0
    success_threshold: float = 0.5
    drift_weight: float = 0.0
    discrete_dims: tuple[int, ...] = ()


def per_step_error(pred: np.ndarray, expert: np.ndarray, std: np.ndarray, continuous: np.ndarray) -> np.ndarray:
    """e_h: (B, H) mean over continuous dims of the std-normalized squared error."""
    z = (pred[..., continuous] - expert[..., continuous]) / std[continuous]
    return (z**2).mean(axis=-1)


def discrete_mismatch(pred: np.ndarray, expert: np.ndarray, mids: np.ndarray, dims: np.ndarray) -> np.ndarray:
    """(B, H) mean over discrete dims of a sign mismatch around each dimension's midrange."""
    if dims.size == 0:
        return np.zeros(pred.shape[:2])
    a = pred[..., dims] > mids[dims]
    b = expert[..., dims] > mids[dims]
    return (a != b).mean(axis=-1)


def drift_after_prefix(pred: np.ndarray, expert: np.ndarray, mask: np.ndarray, std: np.ndarray,
                       continuous: np.ndarray, cs: list[int]) -> np.ndarray:
    """How far the state after executing the prefix open-loop drifts from the expert's, in action units:
    drift_C = (1/|D_c|) Σ_{a∈D_c} (Σ_{h<C, m_h} (Â_{h,a} − A*_{h,a}) / σ_a)²  (delta-action control integrates
    the action error into a position error). Returns (B, |cs|)."""
    z = np.where(mask[..., None], (pred[..., continuous] - expert[..., continuous]) / std[continuous], 0.0)
    cum = np.cumsum(z, axis=1)[:, np.asarray(cs) - 1]
    return (cum**2).mean(axis=-1)


def prefix_metrics(err: np.ndarray, mask: np.ndarray, cs: list[int]) -> dict[str, np.ndarray]:
    """For every C in ``cs``: mse, sum, last-step error and valid count over the prefix h < C. Arrays (B, |cs|).

    One chunk serves all C: prefix sums of the masked per-step error are taken once.
    """
    e = np.where(mask, err, 0.0)
    csum = np.cumsum(e, axis=1)
    ccount = np.cumsum(mask, axis=1)
    idx = np.asarray(cs) - 1
    s = csum[:, idx]
    n = ccount[:, idx]
    last_idx = np.clip(n - 1, 0, None)
    last = np.take_along_axis(err, last_idx, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        mse = np.where(n > 0, s / np.maximum(n, 1), np.nan)
    return {"mse": mse, "sum": s, "last": np.where(n > 0, last, np.nan), "n_valid": n}


def query_reward(sum_err_executed: np.ndarray | float, horizon: int, cfg: ProxyConfig,
                 drift_executed: np.ndarray | float = 0.0) -> np.ndarray:
    """R_proxy = −λ_proxy · (Σ_{h<L} e_h + β_drift · drift_L) / H for the executed prefix."""
    total = np.asarray(sum_err_executed, dtype=np.float64) + cfg.drift_weight * np.asarray(drift_executed, dtype=np.float64)
    return -cfg.reward_scale * total / horizon


def episode_success_proxy(sum_errs: np.ndarray, lengths: np.ndarray, cfg: ProxyConfig) -> bool:
    """1[(Σ_j Σ_{h<L_j} e_h) / Σ_j L_j ≤ θ_succ]: the episode 'succeeds' when its mean executed error is small."""
    total = float(np.sum(lengths))
    return bool(total > 0 and float(np.sum(sum_errs)) / total <= cfg.success_threshold)
