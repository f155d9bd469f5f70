"""Stochastic sampling of the built-in flow policy, so that a chunk has an exact log-likelihood (the paper's NOISE and
SDE rows: RL fine-tuning of the flow policy's own weights, RLinf's Flow-Noise and Flow-SDE).

The flow sampler (``sampler/flow.py``) integrates dx/dτ = v_θ(o, τ, x) from τ = 1 to 0 in K Euler steps of size
Δ = 1/K. Both methods make every step a Gaussian transition

    x_{i+1} ~ N(μ_i, diag σ_i²),     log π(x_{i+1} | x_i) = Σ_d [−(x_{i+1} − μ_i)²/(2σ_i²) − log σ_i − ½ log 2π],

so the chain's log-likelihood is the sum over its K steps:

- **flow-noise** (ReinFlow's learnable exploration noise): μ_i = x_i − Δ·v_θ(o, τ_i, x_i), and σ_i = σ_φ(o, τ_i) from
  a small noise network, bounded to [σ_min, σ_max];
- **flow-sde** (Flow-GRPO's ODE-to-SDE conversion, same marginals as the ODE): with σ_τ = a·√(τ/(1 − τ)) and the
  score ∇ log p_τ(x) = −(x + (1 − τ)·v)/τ (x_τ = τ ε + (1 − τ) A),
      μ_i = x_i − Δ·[v + σ_τ²/(2τ)·(x_i + (1 − τ)·v)],     σ_i = σ_τ·√Δ;
  τ in σ_τ is clamped to 1 − Δ (σ_1 is infinite; Flow-GRPO takes the next step's), and a = 0 is the ODE exactly.

On a tiled-latent sampler (trained with ε = tile(N(0, I_A))) the step noise is still full-rank over (H, A): the SDE's
marginals are then those of a full-noise flow, an approximation off the subspace the sampler was trained on.

A chunk is a deterministic function of (o, w) with w ~ N(0, I) of shape (K + 1, H, A): w_0 gives the starting noise
(tiled as the sampler's latent is) and w_i the step noise ξ_i, x_{i+1} = μ_i + σ_i ξ_i (the reparameterization). So
the elastic loop runs it as it runs any sampler, and the update recomputes the chain from the (o, w) it recorded.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from eqrl_offline.eqrl.policy import QueryDecision
from eqrl_offline.sampler.flow import (
    FlowConfig,
    FlowSampler,
    Normalizer,
    VelocityNet,
    noise_from_latent,
    tau_embedding,
)
from eqrl_offline.sampler.interface import FrozenSampler

METHODS = ("flow-noise", "flow-sde")
LOG_2PI = math.log(2.0 * math.pi)


class NoiseNet(nn.Module):
    """σ_φ(o, τ) ∈ [σ_min, σ_max]^{H×A}: ReinFlow's exploration-noise network (state and time in, one σ per chunk
    entry out); it starts at the middle of its range."""

    def __init__(self, cfg: FlowConfig, sigma_min: float, sigma_max: float, hidden: int = 128):
        super().__init__()
        self.cfg, self.lo, self.hi = cfg, float(sigma_min), float(sigma_max)
        self.body = nn.Sequential(nn.Linear(cfg.obs_dim + cfg.tau_embed, hidden), nn.SiLU(), nn.Linear(hidden, hidden),
                                  nn.SiLU(), nn.Linear(hidden, cfg.horizon * cfg.action_dim))
        nn.init.zeros_(self.body[-1].weight)
        nn.init.zeros_(self.body[-1].bias)

    def forward(self, obs_n: torch.Tensor, tau: torch.Tensor) -> torch.Tensor:
        h = torch.cat([obs_n, tau_embedding(tau, self.cfg.tau_embed)], dim=-1)
        s = torch.sigmoid(self.body(h)).reshape(-1, self.cfg.horizon, self.cfg.action_dim)
        return self.lo + (self.hi - self.lo) * s


def sde_sigma(tau: float, dt: float, a: float) -> float:
    """σ_τ = a·√(τ/(1 − τ)), τ clamped to 1 − Δ (Flow-GRPO's noise schedule; a is RLinf's ``noise_level``)."""
    t = min(tau, 1.0 - dt)
    return a * math.sqrt(t / (1.0 - t)) if t > 0 else 0.0


def sde_step(x: torch.Tensor, v: torch.Tensor, tau: float, dt: float, a: float) -> tuple[torch.Tensor, float]:
    """μ = x − Δ·[v + σ_τ²/(2τ)·(x + (1 − τ)·v)],  σ = σ_τ·√Δ  (the ODE-to-SDE step; a = 0 gives x − Δ·v exactly)."""
    s = sde_sigma(tau, dt, a)
    return x - dt * (v + (s * s / (2.0 * tau)) * (x + (1.0 - tau) * v)), s * math.sqrt(dt)


def noise_step(x: torch.Tensor, v: torch.Tensor, dt: float, sigma: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """μ = x − Δ·v (the Euler step),  σ = σ_φ(o, τ)  (ReinFlow)."""
    return x - dt * v, sigma


def gaussian_logprob(x_next: torch.Tensor, mean: torch.Tensor, std: torch.Tensor | float) -> torch.Tensor:
    """log N(x_next; μ, diag σ²) summed over the chunk's entries: Σ_d [−(x − μ)²/(2σ²) − log σ − ½ log 2π], (B,)."""
    std = torch.as_tensor(std, dtype=x_next.dtype, device=x_next.device).expand_as(x_next)
    z = (x_next - mean) / std
    return (-0.5 * z * z - torch.log(std) - 0.5 * LOG_2PI).flatten(1).sum(-1)


class FlowPolicy(nn.Module):
    """The policy being fine-tuned: velocity net v_θ (trained), its frozen start v_ref, and for flow-noise σ_φ."""

    def __init__(self, cfg: FlowConfig, net: VelocityNet, ref: VelocityNet, norm: Normalizer, method: str, k: int,
                 noise_level: float = 0.1, sigma_min: float = 0.08, sigma_max: float = 0.16):
        super().__init__()
        if method not in METHODS:
            raise ValueError(f"method {method!r}; expected one of {METHODS}")
        self.cfg, self.method, self.k, self.a, self.norm = cfg, method, int(k), float(noise_level), norm
        self.net, self.ref = net, ref
        for p in self.ref.parameters():
            p.requires_grad_(False)
        self.noise = NoiseNet(cfg, sigma_min, sigma_max) if method == "flow-noise" else None

    def obs_n(self, obs: torch.Tensor) -> torch.Tensor:
        return (obs - self.norm.obs_mean) / self.norm.obs_std

    def x1(self, w: torch.Tensor) -> torch.Tensor:
        """The starting noise from w_0, mapped as the sampler's own latent (tiled: its first A entries)."""
        w0 = w[:, 0]
        return noise_from_latent(w0[:, 0] if self.cfg.latent == "tiled" else w0, self.cfg)

    def step(self, net: VelocityNet, obs_n: torch.Tensor, x: torch.Tensor, i: int):
        """(μ_i, σ_i) of step i (τ_i = 1 − i/K) under velocity net ``net``."""
        dt = 1.0 / self.k
        tau = 1.0 - i * dt
        tt = torch.full((x.shape[0],), tau, device=x.device)
        v = net(obs_n, tt, x)
        if self.method == "flow-sde":
            return sde_step(x, v, tau, dt, self.a)
        return noise_step(x, v, dt, self.noise(obs_n, tt))

    def chain(self, obs_n: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
        """x_0 (the starting noise), x_1, ..., x_K (the normalized chunk) from w: (B, K + 1, H, A)."""
        xs = [self.x1(w)]
        for i in range(self.k):
            mean, std = self.step(self.net, obs_n, xs[-1], i)
            xs.append(mean + std * w[:, i + 1])
        return torch.stack(xs, dim=1)

    def step_logprobs(self, obs_n: torch.Tensor, xs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Per step i: log π_θ(x_{i+1} | x_i) and KL(N(μ_θ, σ²) ‖ N(μ_ref, σ²)) = Σ_d (μ_θ − μ_ref)²/(2σ²) (σ as the
        step took it, held fixed), both (B, K)."""
        lps, kls = [], []
        for i in range(self.k):
            mean, std = self.step(self.net, obs_n, xs[:, i], i)
            with torch.no_grad():
                ref_mean, _ = self.step(self.ref, obs_n, xs[:, i], i)
            lps.append(gaussian_logprob(xs[:, i + 1], mean, std))
            var = torch.as_tensor(std, dtype=mean.dtype).detach() ** 2
            kls.append(((mean - ref_mean) ** 2 / (2.0 * var)).flatten(1).sum(-1))
        return torch.stack(lps, dim=1), torch.stack(kls, dim=1)

    def to_actions(self, x: torch.Tensor) -> torch.Tensor:
        return x * self.norm.act_std + self.norm.act_mean

    def deterministic(self) -> FlowSampler:
        """The ODE sampler of the weights as they stand (what eval, score and viz run), on a copy of them."""
        import copy

        return FlowSampler(self.cfg, copy.deepcopy(self.net), self.norm)


class StochasticSampler(FrozenSampler):
    """The fine-tuned policy as the elastic loop's sampler: w of shape (K + 1, H, A), the chunk x_K in action units.
    Deterministic given (o, w); only its own K is accepted."""

    def __init__(self, policy: FlowPolicy):
        super().__init__()
        self.policy = policy
        cfg = policy.cfg
        self.horizon, self.action_dim, self.obs_dim = cfg.horizon, cfg.action_dim, cfg.obs_dim
        self.latent_shape = (policy.k + 1, cfg.horizon, cfg.action_dim)
        self.device = torch.device("cpu")
        self.sampler_id = "stochastic"

    def _generate(self, obs: torch.Tensor, w: torch.Tensor, k: int) -> torch.Tensor:
        if k != self.policy.k:
            raise ValueError(f"this chain samples with K = {self.policy.k}, asked for {k}")
        return self.policy.to_actions(self.policy.chain(self.policy.obs_n(obs), w)[:, -1])


class ChainSchedule:
    """The fixed cell (K, C) at which the policy runs and is fine-tuned; w ~ N(0, I) of the chain's shape, kept per
    query (``u``) so the update can recompute the chain."""

    def __init__(self, sampler: StochasticSampler, c: int, name: str = "finetune"):
        self.sampler, self.c, self.name = sampler, int(c), name

    def decide(self, obs, rng) -> QueryDecision:
        import numpy as np

        b = obs.shape[0]
        w = self.sampler.gaussian_latent(rng, b)
        return QueryDecision(w=w, K=np.full(b, self.sampler.policy.k), C=np.full(b, self.c), s=np.zeros(b),
                             q_std=np.zeros(b), u=w.reshape(b, -1))
