"""Actor (shared encoder, three stochastic heads) and a vectorized critic ensemble (paper §3.2–3.3)."""

from __future__ import annotations

import math

import torch
from torch import nn

LOG_STD_MIN, LOG_STD_MAX = -5.0, 2.0


def mlp(inp: int, hidden: int, out: int, layers: int = 2) -> nn.Sequential:
    mods: list[nn.Module] = []
    d = inp
    for _ in range(layers):
        mods += [nn.Linear(d, hidden), nn.LayerNorm(hidden), nn.SiLU()]
        d = hidden
    mods.append(nn.Linear(d, out))
    return nn.Sequential(*mods)


def squashed_gaussian(mean: torch.Tensor, log_std: torch.Tensor, deterministic: bool) -> tuple[torch.Tensor, torch.Tensor]:
    """y = tanh(x), x ~ N(mean, std); returns (y, log π(y)) summed over the last dim (tanh Jacobian included)."""
    std = log_std.exp()
    x = mean if deterministic else mean + std * torch.randn_like(mean)
    y = torch.tanh(x)
    logp = (-0.5 * ((x - mean) / std) ** 2 - log_std - 0.5 * math.log(2 * math.pi)).sum(-1)
    logp = logp - (2 * (math.log(2.0) - x - nn.functional.softplus(-2 * x))).sum(-1)
    return y, logp


class Actor(nn.Module):
    """u = (w, z^K, z^C) ~ π(·|o): w = m·tanh(·) (m the action magnitude), z^K, z^C = tanh(·) ∈ [−1, 1]."""

    def __init__(self, obs_dim: int, w_dim: int, hidden: int, magnitude: float):
        super().__init__()
        self.w_dim = w_dim
        self.magnitude = magnitude
        self.encoder = mlp(obs_dim, hidden, hidden, layers=2)
        self.w_head = nn.Linear(hidden, 2 * w_dim)
        self.k_head = nn.Linear(hidden, 2)
        self.c_head = nn.Linear(hidden, 2)

    def encode(self, obs_n: torch.Tensor) -> torch.Tensor:
        """The shared encoder's features h(o); every head reads them."""
        return torch.nn.functional.silu(self.encoder(obs_n))

    def forward(self, obs_n: torch.Tensor, deterministic: bool = False, use_k: bool = True, use_c: bool = True,
                deterministic_z: bool | None = None, h: torch.Tensor | None = None):
        """Returns w, z^K, z^C (each (B, ·)) and log π(u|o) over the active heads.

        ``deterministic`` takes the mode of w; ``deterministic_z`` (default: the same) that of z^K, z^C; ``h`` reuses
        encoder features already computed for ``obs_n``."""
        h = self.encode(obs_n) if h is None else h
        out, logps = [], []
        det_z = deterministic if deterministic_z is None else deterministic_z
        for head, active, det in ((self.w_head, True, deterministic), (self.k_head, use_k, det_z), (self.c_head, use_c, det_z)):
            mean, log_std = head(h).chunk(2, dim=-1)
            log_std = torch.clamp(log_std, LOG_STD_MIN, LOG_STD_MAX)
            y, lp = squashed_gaussian(mean, log_std, det)
            out.append(y)
            if active:
                logps.append(lp)
        w = out[0] * self.magnitude
        logp = torch.stack(logps, 0).sum(0) - self.w_dim * math.log(self.magnitude)
        return w, out[1].squeeze(-1), out[2].squeeze(-1), logp

    def mode_w(self, obs_n: torch.Tensor, h: torch.Tensor | None = None) -> torch.Tensor:
        """w_π(o) = mode(π_w(·|o)) = m·tanh(mean)."""
        h = self.encode(obs_n) if h is None else h
        mean, _ = self.w_head(h).chunk(2, dim=-1)
        return torch.tanh(mean) * self.magnitude


class EnsembleLinear(nn.Module):
    """M stacked linear layers applied in one batched matmul: (M, B, in) -> (M, B, out)."""

    def __init__(self, members: int, inp: int, out: int):
        super().__init__()
        bound = 1.0 / math.sqrt(inp)
        self.weight = nn.Parameter(torch.empty(members, inp, out).uniform_(-bound, bound))
        self.bias = nn.Parameter(torch.empty(members, 1, out).uniform_(-bound, bound))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.baddbmm(self.bias, x, self.weight)


class CriticEnsemble(nn.Module):
    """{Q^(i)(o, ũ)}_{i=1..M}, ũ = [w/m, K̄, C̄]; vectorized over members (stacked weights, no Python loop).

    The first layer sees the same input in every member, so it runs as ONE matmul against the members'
    weights laid side by side; the later layers are one batched matmul each."""

    def __init__(self, obs_dim: int, u_dim: int, hidden: int, members: int):
        super().__init__()
        self.members = members
        self.hidden = hidden
        self.l1 = EnsembleLinear(members, obs_dim + u_dim, hidden)
        self.l2 = EnsembleLinear(members, hidden, hidden)
        self.l3 = EnsembleLinear(members, hidden, 1)
        self.norm1 = nn.LayerNorm(hidden)
        self.norm2 = nn.LayerNorm(hidden)

    def forward(self, obs_n: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """(B, obs), (B, u) -> (M, B) Q-values."""
        x = torch.cat([obs_n, u], dim=-1)
        m, d_in, hid = self.l1.weight.shape
        w1 = self.l1.weight.permute(1, 0, 2).reshape(d_in, m * hid)
        h = (x @ w1).reshape(x.shape[0], m, hid).transpose(0, 1) + self.l1.bias
        h = torch.nn.functional.silu(self.norm1(h))
        h = torch.nn.functional.silu(self.norm2(self.l2(h)))
        return self.l3(h).squeeze(-1)


class LoopCriticEnsemble(nn.Module):
    """The same ensemble as M separate modules in a Python loop (the benchmark's baseline only)."""

    def __init__(self, obs_dim: int, u_dim: int, hidden: int, members: int):
        super().__init__()
        self.nets = nn.ModuleList(
            nn.Sequential(nn.Linear(obs_dim + u_dim, hidden), nn.LayerNorm(hidden), nn.SiLU(),
                          nn.Linear(hidden, hidden), nn.LayerNorm(hidden), nn.SiLU(), nn.Linear(hidden, 1))
            for _ in range(members))

    def forward(self, obs_n: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        x = torch.cat([obs_n, u], dim=-1)
        return torch.stack([n(x).squeeze(-1) for n in self.nets], 0)
