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


HALF_LOG_2PI = 0.5 * math.log(2 * math.pi)


def squashed_gaussian(mean: torch.Tensor, log_std: torch.Tensor, eps: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """y = tanh(x), x = mean + std·ε (ε ~ N(0, I); ε = 0 gives the mode); returns y and log π(y) per dimension:

        log π(y) = log N(x; mean, std) − log(1 − tanh² x) = −ε²/2 − log std − log(2π)/2 − 2(log 2 − x − softplus(−2x))
    """
    x = mean + log_std.exp() * eps
    logp = -0.5 * eps.square() - log_std - HALF_LOG_2PI - 2 * (math.log(2.0) - x - nn.functional.softplus(-2 * x))
    return torch.tanh(x), logp


class Actor(nn.Module):
    """u = (w, z^K, z^C) ~ π(·|o): w = m·tanh(·) (m the action magnitude), z^K, z^C = tanh(·) ∈ [−1, 1]."""

    for_compile = False  # log π summed by a mask (EQRLAgent.compile_losses sets it): the same value, other rounding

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
        encoder features already computed for ``obs_n``. The three heads run as one matmul and one squashed Gaussian
        over [w, z^K, z^C]; the noise is drawn head by head (w, then z^K, then z^C), as three separate heads would."""
        h = self.encode(obs_n) if h is None else h
        det_z = deterministic if deterministic_z is None else deterministic_z
        n, wd = h.shape[0], self.w_dim
        heads = (self.w_head, self.k_head, self.c_head)
        out = nn.functional.linear(h, torch.cat([hd.weight for hd in heads]), torch.cat([hd.bias for hd in heads]))
        mean = torch.cat([out[:, :wd], out[:, 2 * wd:2 * wd + 1], out[:, 2 * wd + 2:2 * wd + 3]], -1)
        log_std = torch.cat([out[:, wd:2 * wd], out[:, 2 * wd + 1:2 * wd + 2], out[:, 2 * wd + 3:]], -1)
        noise = [(wd, deterministic), (1, det_z), (1, det_z)]
        eps = torch.cat([h.new_zeros(n, d) if det else torch.randn(n, d, dtype=h.dtype, device=h.device) for d, det in noise], -1)
        y, lp = squashed_gaussian(mean, torch.clamp(log_std, LOG_STD_MIN, LOG_STD_MAX), eps)
        if self.for_compile:  # the same sum over slices: inductor's CPU code generator miscompiles the column selects
            logp = lp[:, :wd + int(use_k)].sum(-1) - wd * math.log(self.magnitude)
            if use_c:
                logp = logp + lp[:, wd + 1:].sum(-1)
            return y[:, :wd] * self.magnitude, y[:, wd], y[:, wd + 1], logp
        logp = lp[:, :wd].sum(-1) - wd * math.log(self.magnitude)
        if use_k:
            logp = logp + lp[:, wd]
        if use_c:
            logp = logp + lp[:, wd + 1]
        return y[:, :wd] * self.magnitude, y[:, wd], y[:, wd + 1], logp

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

    Every layer is one batched matmul over the members, in the (M, B, ·) layout throughout: the first layer reads the
    same input in every member through a stride-0 view (no copy), so LayerNorm and SiLU run on contiguous tensors and
    no layer needs a transpose. (The update's first version ran the first layer as one (B, in) @ (in, M·hidden) matmul
    and transposed its output; ``experiments/reference_update.py`` keeps it, to time and test against.)"""

    for_compile = False  # the last layer as a product and a sum (EQRLAgent.compile_losses sets it): other rounding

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
        inplace = not torch.is_grad_enabled()  # no backward pass will read the LayerNorm outputs
        h = torch.nn.functional.silu(self.norm1(self.l1(x.expand(self.members, *x.shape))), inplace=inplace)
        h = torch.nn.functional.silu(self.norm2(self.l2(h)), inplace=inplace)
        if self.for_compile:  # the last layer (one output) as a product and a sum that inductor fuses into the one above
            return (h * self.l3.weight.transpose(1, 2)).sum(-1) + self.l3.bias[..., 0]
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
