"""Schedule math of EQRL (paper §3.2–3.3), each equation one function, torch or numpy alike.

Notation follows the paper: residual proposals z^K, z^C ∈ [−1, 1] -> ΔK, ΔC; signed difficulty s(o);
priors K^p, C^p; final continuous schedule K̂ = K^p + λ_r g ΔK, Ĉ = C^p + λ_r g ΔC; integer execution
values K, C (clip and round); normalized critic coordinates K̄, C̄ ∈ [−1, 1].
"""

from __future__ import annotations

import torch

from eqrl_offline.eqrl.config import EQRLConfig


def residuals(z_k: torch.Tensor, z_c: torch.Tensor, cfg: EQRLConfig) -> tuple[torch.Tensor, torch.Tensor]:
    """ΔK = z^K·(Kmax − Kmin)/2 and ΔC = z^C·(Cmax − Cmin)/2: bounded residuals around (K0, C0).

    With z ∈ [−1, 1] a residual spans half the range either way, so K0 + ΔK covers [Kmin, Kmax] whenever K0 is
    central; clipping (:func:`execute`) keeps it valid otherwise. A disabled dimension has ΔK = 0 (or ΔC = 0).
    """
    dk = z_k * (cfg.k_max - cfg.k_min) / 2.0 if cfg.elastic_k else torch.zeros_like(z_k)
    dc = z_c * (cfg.c_max - cfg.c_min) / 2.0 if cfg.elastic_c else torch.zeros_like(z_c)
    return dk, dc


def centered_rank(d: torch.Tensor) -> torch.Tensor:
    """r_c = 2·rank(d) − 1 ∈ [−1, 1], rank the percentile rank within the batch (ties share the mean rank)."""
    n = d.shape[0]
    if n == 1:
        return torch.zeros_like(d)
    less = (d[None, :] < d[:, None]).float().sum(1)
    equal = (d[None, :] == d[:, None]).float().sum(1) - 1.0
    rank = (less + 0.5 * equal) / (n - 1)
    return 2.0 * rank - 1.0


def signed_difficulty(d: torch.Tensor, cfg: EQRLConfig, rank: torch.Tensor | None = None) -> torch.Tensor:
    """s(o) = tanh(τ·r_c(o)) (``rank_tanh``) or tanh(τ·d(o)) (``raw``), τ = prior scale × signal scale.

    ``d`` is the normalized q_std score; ``rank`` an externally computed percentile rank in [0, 1] (running
    statistics during rollout), else the batch's own centered rank (batch statistics during updates).
    """
    if cfg.signal == "raw":
        return torch.tanh(cfg.tau * d)
    r_c = centered_rank(d) if rank is None else 2.0 * rank - 1.0
    return torch.tanh(cfg.tau * r_c)


def _pos(x: torch.Tensor) -> torch.Tensor:
    return torch.clamp(x, min=0.0)


def step_prior(s: torch.Tensor, cfg: EQRLConfig) -> torch.Tensor:
    """K^p = K0 + [s]_+ (Kmax − K0) − [−s]_+ (K0 − Kmin)."""
    if not cfg.use_difficulty_prior or not cfg.elastic_k:
        return torch.full_like(s, float(cfg.k0))
    return cfg.k0 + _pos(s) * (cfg.k_max - cfg.k0) - _pos(-s) * (cfg.k0 - cfg.k_min)


def chunk_prior(s: torch.Tensor, cfg: EQRLConfig) -> torch.Tensor:
    """C^p = C0 − [s]_+ (C0 − Cmin) + [−s]_+ (Cmax − C0)."""
    if not cfg.use_difficulty_prior or not cfg.elastic_c:
        return torch.full_like(s, float(cfg.c0))
    return cfg.c0 - _pos(s) * (cfg.c0 - cfg.c_min) + _pos(-s) * (cfg.c_max - cfg.c0)


def continuous_schedule(s: torch.Tensor, z_k: torch.Tensor, z_c: torch.Tensor, cfg: EQRLConfig) -> tuple[torch.Tensor, torch.Tensor]:
    """K̂ = K^p(o) + λ_r g ΔK,  Ĉ = C^p(o) + λ_r g ΔC, clipped to [Kmin, Kmax] × [Cmin, Cmax]."""
    dk, dc = residuals(z_k, z_c, cfg)
    lam = cfg.residual_authority * cfg.schedule_gate
    k_hat = torch.clamp(step_prior(s, cfg) + lam * dk, cfg.k_min, cfg.k_max)
    c_hat = torch.clamp(chunk_prior(s, cfg) + lam * dc, cfg.c_min, cfg.c_max)
    return k_hat, c_hat


def execute(k_hat: torch.Tensor, c_hat: torch.Tensor, cfg: EQRLConfig) -> tuple[torch.Tensor, torch.Tensor]:
    """Integer execution values: K = round(clip(K̂)), C = round(clip(Ĉ)) (rounding only here)."""
    k = torch.round(torch.clamp(k_hat, cfg.k_min, cfg.k_max)).long()
    c = torch.round(torch.clamp(c_hat, cfg.c_min, cfg.c_max)).long()
    return k, c


def normalize_k(k_hat: torch.Tensor, cfg: EQRLConfig) -> torch.Tensor:
    """K̄ = 2 (K̂ − Kmin)/(Kmax − Kmin) − 1 (0 when the range is a point)."""
    span = cfg.k_max - cfg.k_min
    return 2.0 * (k_hat - cfg.k_min) / span - 1.0 if span > 0 else torch.zeros_like(k_hat)


def normalize_c(c_hat: torch.Tensor, cfg: EQRLConfig) -> torch.Tensor:
    """C̄ = 2 (Ĉ − Cmin)/(Cmax − Cmin) − 1 (0 when the range is a point)."""
    span = cfg.c_max - cfg.c_min
    return 2.0 * (c_hat - cfg.c_min) / span - 1.0 if span > 0 else torch.zeros_like(c_hat)


def allocation(k_bar: torch.Tensor, c_bar: torch.Tensor) -> torch.Tensor:
    """a_alloc = K̄^01 − C̄^01 with K̄^01 = (K̄ + 1)/2, C̄^01 = (C̄ + 1)/2: high = more steps, shorter chunks."""
    return (k_bar + 1.0) / 2.0 - (c_bar + 1.0) / 2.0


def alignment_loss(a_alloc: torch.Tensor, s: torch.Tensor) -> torch.Tensor:
    """Pushes sign(a_alloc) towards sign(s): a hinge mean(|s| · [−sign(s)·a_alloc]_+ ) plus a small pull
    (s − a_alloc)² that keeps a_alloc proportional to s where both signs already agree."""
    hinge = torch.clamp(-torch.sign(s) * a_alloc, min=0.0) * s.abs()
    return (hinge + 0.1 * (s - a_alloc) ** 2).mean()


class RunningStats:
    """Running mean/variance of q_std (rollout) and a running percentile rank through a reservoir of recent
    scores, so a single query's rank is defined (batch statistics are used during updates instead)."""

    def __init__(self, momentum: float = 0.01, reservoir: int = 1024):
        self.momentum = momentum
        self.mean = 0.0
        self.var = 1.0
        self.count = 0
        self.buf = torch.zeros(reservoir)
        self.filled = 0
        self.pos = 0

    def update(self, x: torch.Tensor) -> None:
        x = x.detach().float().reshape(-1).cpu()
        if x.numel() == 0:
            return
        m, v = float(x.mean()), float(x.var(unbiased=False)) if x.numel() > 1 else 0.0
        if self.count == 0:
            self.mean, self.var = m, max(v, 1e-8)
        else:
            a = self.momentum
            self.mean = (1 - a) * self.mean + a * m
            self.var = (1 - a) * self.var + a * (v + (m - self.mean) ** 2)
        self.count += x.numel()
        for val in x:
            self.buf[self.pos] = val
            self.pos = (self.pos + 1) % len(self.buf)
            self.filled = min(self.filled + 1, len(self.buf))

    def normalize(self, x: torch.Tensor) -> torch.Tensor:
        return (x - self.mean) / (self.var**0.5 + 1e-8)

    def percentile(self, x: torch.Tensor) -> torch.Tensor:
        """Percentile rank in [0, 1] of each x among the recent scores (0.5 before any were seen)."""
        if self.filled == 0:
            return torch.full_like(x, 0.5)
        ref = self.buf[: self.filled].to(x.device)
        less = (ref[None, :] < x[:, None]).float().mean(1)
        eq = (ref[None, :] == x[:, None]).float().mean(1)
        return less + 0.5 * eq

    def state(self) -> dict:
        return {"mean": self.mean, "var": self.var, "count": self.count, "buf": self.buf.tolist(),
                "filled": self.filled, "pos": self.pos, "momentum": self.momentum}

    def load(self, d: dict) -> None:
        self.mean, self.var, self.count = d["mean"], d["var"], d["count"]
        self.buf = torch.tensor(d["buf"])
        self.filled, self.pos, self.momentum = d["filled"], d["pos"], d["momentum"]
