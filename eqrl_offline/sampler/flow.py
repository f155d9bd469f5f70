"""Built-in flow-matching chunk policy, like π0's action expert (paper §3.1; Black et al. 2024).

Conditional flow matching over a chunk A ∈ R^{H×A}:
    x_τ = τ·ε + (1 − τ)·A,     velocity target  u = ε − A,     τ ~ 0.999·Beta(α=1.5, β=1) + 0.001,
and sampling integrates dx/dτ = v_θ(o, τ, x) with Euler from τ = 1 (x_1 = ε) to τ = 0 in K steps:
    x_{τ − 1/K} = x_τ − (1/K)·v_θ(o, τ, x_τ).

``predict="data"``: the network outputs the chunk estimate Â_θ(o, τ, x_τ) and the velocity is the one it implies,
    v_θ = (x_τ − Â_θ)/τ        (from u = (x_τ − A)/τ),   trained on ‖Â_θ − A‖²,
whose minimiser is the same E[u | o, x_τ]. The network then never has to carry the H×A noise through its width: a
velocity network narrower than H·A (hidden 256 against ALOHA's 50 × 14 = 700) cannot, and its chunks keep noise.

Latent w (what an EQRL adaptor chooses): with ``latent="tiled"`` (default, the DSRL-π0 convention)
w ∈ R^A is one noise vector repeated over the H steps, ε = tile(w); with ``latent="full"`` w ∈ R^{H×A} is
the whole noise. Training draws ε from the same mapping (ε = tile(N(0, I_A)) when tiled), so the sampler's
latent prior is exactly N(0, I) over ``latent_shape``.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
from safetensors.torch import save_file
from torch import nn

from eqrl_offline.checkpoint import load_tensors, match_state_dict, read_config
from eqrl_offline.errors import EqrlError
from eqrl_offline.sampler.interface import FrozenSampler, tile_latent

CONFIG_NAME = "config.json"
PREDICT = ("velocity", "data")
WEIGHTS_NAME = "model.safetensors"
NORM_NAME = "normalization.safetensors"


@dataclass
class FlowConfig:
    """Everything needed to rebuild the network; saved as ``config.json`` beside the weights."""

    obs_dim: int
    action_dim: int
    horizon: int = 50
    latent: str = "tiled"  # "tiled" (w ∈ R^A, DSRL-π0) or "full" (w ∈ R^{H×A})
    hidden: int = 512
    layers: int = 4
    tau_embed: int = 64
    beta_alpha: float = 1.5
    beta_beta: float = 1.0
    features: dict = field(default_factory=dict)  # the store's feature schema the sampler was trained on
    store_fingerprint: str = ""
    kind: str = "eqrl-flow"
    predict: str = "velocity"  # "velocity": the net is v_θ; "data": it is Â_θ and v_θ = (x_τ − Â_θ)/τ

    @property
    def latent_shape(self) -> tuple[int, ...]:
        return (self.action_dim,) if self.latent == "tiled" else (self.horizon, self.action_dim)


def tau_embedding(tau: torch.Tensor, dim: int) -> torch.Tensor:
    """Sinusoidal embedding of τ ∈ [0, 1] (as π0's time embedding), (B,) -> (B, dim)."""
    half = dim // 2
    freqs = torch.exp(torch.linspace(0.0, math.log(1000.0), half, device=tau.device))
    ang = tau[:, None] * freqs[None, :] * math.pi
    return torch.cat([torch.sin(ang), torch.cos(ang)], dim=-1)


class ResidualBlock(nn.Module):
    def __init__(self, width: int):
        super().__init__()
        self.norm = nn.LayerNorm(width)
        self.fc1 = nn.Linear(width, width)
        self.fc2 = nn.Linear(width, width)

    def forward(self, h: torch.Tensor) -> torch.Tensor:
        return h + self.fc2(torch.nn.functional.silu(self.fc1(self.norm(h))))


class VelocityNet(nn.Module):
    """v_θ(o, τ, x_τ): an MLP with residual blocks over [normalized state, τ embedding, flattened x_τ]."""

    def __init__(self, cfg: FlowConfig):
        super().__init__()
        self.cfg = cfg
        flat = cfg.horizon * cfg.action_dim
        self.inp = nn.Linear(cfg.obs_dim + cfg.tau_embed + flat, cfg.hidden)
        self.blocks = nn.Sequential(*[ResidualBlock(cfg.hidden) for _ in range(cfg.layers)])
        self.out = nn.Sequential(nn.LayerNorm(cfg.hidden), nn.Linear(cfg.hidden, flat))

    def head(self, obs_n: torch.Tensor, tau: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
        """The network's own output: v_θ, or Â_θ when ``predict="data"``."""
        b = x.shape[0]
        h = torch.cat([obs_n, tau_embedding(tau, self.cfg.tau_embed), x.reshape(b, -1)], dim=-1)
        return self.out(self.blocks(self.inp(h))).reshape(b, self.cfg.horizon, self.cfg.action_dim)

    def forward(self, obs_n: torch.Tensor, tau: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
        """v_θ(o, τ, x_τ)."""
        y = self.head(obs_n, tau, x)
        return (x - y) / tau[:, None, None] if self.cfg.predict == "data" else y


@dataclass
class Normalizer:
    """Mean/std normalization of states and actions (std floored so constant dimensions map to 0)."""

    obs_mean: torch.Tensor
    obs_std: torch.Tensor
    act_mean: torch.Tensor
    act_std: torch.Tensor

    @staticmethod
    def from_stats(obs: dict, act: dict) -> Normalizer:
        def t(x):
            return torch.as_tensor(np.asarray(x, dtype=np.float32))

        return Normalizer(t(obs["mean"]), t(obs["std"]).clamp_min(1e-2), t(act["mean"]), t(act["std"]).clamp_min(1e-2))

    def to(self, device: torch.device) -> Normalizer:
        return Normalizer(*(v.to(device) for v in (self.obs_mean, self.obs_std, self.act_mean, self.act_std)))

    def tensors(self) -> dict[str, torch.Tensor]:
        return {"obs_mean": self.obs_mean, "obs_std": self.obs_std, "act_mean": self.act_mean, "act_std": self.act_std}


def noise_from_latent(w: torch.Tensor, cfg: FlowConfig) -> torch.Tensor:
    """The documented latent -> initial noise ε mapping: tiled (B, A) -> (B, H, A), or full (B, H, A) as is."""
    return tile_latent(w, cfg.horizon) if cfg.latent == "tiled" else w.reshape(w.shape[0], cfg.horizon, cfg.action_dim)


def euler_sample(net: VelocityNet, obs_n: torch.Tensor, x1: torch.Tensor, k: int) -> torch.Tensor:
    """Integrate from τ = 1 (x = ε) to τ = 0 in K Euler steps: x ← x − (1/K) v_θ(o, τ, x)."""
    x = x1
    dt = 1.0 / k
    for i in range(k):
        tau = torch.full((x.shape[0],), 1.0 - i * dt, device=x.device)
        x = x - dt * net(obs_n, tau, x)
    return x


def euler_trace(net: VelocityNet, obs_n: torch.Tensor, x1: torch.Tensor, k: int) -> tuple[torch.Tensor, torch.Tensor]:
    """The steps of :func:`euler_sample`, and at each the clean-chunk estimate  Â_i = x_i − τ_i v_θ(o, τ_i, x_i)
    (x_τ = τ ε + (1 − τ) A, so A = x_τ − τ v at the exact velocity): (B, H, A), (B, K, H, A); Â_{K−1} = x_K."""
    x = x1
    dt = 1.0 / k
    est = []
    for i in range(k):
        t = 1.0 - i * dt
        v = net(obs_n, torch.full((x.shape[0],), t, device=x.device), x)
        est.append(x - t * v)
        x = x - dt * v
    return x, torch.stack(est, dim=1)


def flow_matching_loss(net: VelocityNet, obs_n: torch.Tensor, act_n: torch.Tensor, mask: torch.Tensor,
                       eps: torch.Tensor, tau: torch.Tensor) -> torch.Tensor:
    """‖v_θ(o, τ, x_τ) − (ε − A)‖² over valid chunk steps, with x_τ = τ ε + (1 − τ) A; ``predict="data"``:
    ‖Â_θ(o, τ, x_τ) − A‖²."""
    t = tau[:, None, None]
    x_tau = t * eps + (1.0 - t) * act_n
    if net.cfg.predict == "data":
        err = (net.head(obs_n, tau, x_tau) - act_n) ** 2
    else:
        err = (net(obs_n, tau, x_tau) - (eps - act_n)) ** 2
    m = mask[:, :, None].float()
    return (err * m).sum() / (m.sum() * act_n.shape[-1]).clamp_min(1.0)


def sample_tau(batch: int, cfg: FlowConfig, rng: np.random.Generator) -> torch.Tensor:
    """τ = 0.999·Beta(α, β) + 0.001 (π0 weights τ towards 1, the noisy end), from an explicit generator."""
    return torch.as_tensor(0.999 * rng.beta(cfg.beta_alpha, cfg.beta_beta, size=batch) + 0.001, dtype=torch.float32)


class FlowSampler(FrozenSampler):
    """The built-in frozen sampler: a trained :class:`VelocityNet` with its normalization."""

    def __init__(self, cfg: FlowConfig, net: VelocityNet, norm: Normalizer, device: str | torch.device = "cpu",
                 sampler_id: str = ""):
        super().__init__()
        self.cfg = cfg
        self.device = torch.device(device)
        self.net = net.to(self.device).eval()
        for p in self.net.parameters():
            p.requires_grad_(False)
        self.norm = norm.to(self.device)
        self.horizon = cfg.horizon
        self.action_dim = cfg.action_dim
        self.obs_dim = cfg.obs_dim
        self.latent_shape = cfg.latent_shape
        self.sampler_id = sampler_id

    def _generate(self, obs: torch.Tensor, w: torch.Tensor, k: int) -> torch.Tensor:
        obs_n = (obs - self.norm.obs_mean) / self.norm.obs_std
        x = euler_sample(self.net, obs_n, noise_from_latent(w, self.cfg), k)
        return x * self.norm.act_std + self.norm.act_mean

    supports_trace = True

    def _generate_trace(self, obs: torch.Tensor, w: torch.Tensor, k: int, inputs=None) -> tuple[torch.Tensor, torch.Tensor]:
        obs_n = (obs - self.norm.obs_mean) / self.norm.obs_std
        x, est = euler_trace(self.net, obs_n, noise_from_latent(w, self.cfg), k)
        return x * self.norm.act_std + self.norm.act_mean, est * self.norm.act_std + self.norm.act_mean

    def save(self, out: Path) -> None:
        save_checkpoint(out, self.cfg, self.net, self.norm)


def save_checkpoint(out: Path, cfg: FlowConfig, net: VelocityNet, norm: Normalizer) -> None:
    out = Path(out)
    doc = asdict(cfg)
    if doc["predict"] == "velocity":  # the original parametrization: its config stays as before the option existed
        del doc["predict"]
    (out / CONFIG_NAME).write_text(json.dumps(doc, indent=2) + "\n")
    save_file({k: v.detach().cpu().contiguous() for k, v in net.state_dict().items()}, out / WEIGHTS_NAME)
    save_file({k: v.cpu().contiguous() for k, v in norm.tensors().items()}, out / NORM_NAME)


def checkpoint_id(path: Path) -> str:
    """sha256 (first 16 hex) of config + weights: identifies a sampler in provenance and refusals."""
    h = hashlib.sha256()
    for name in (CONFIG_NAME, WEIGHTS_NAME):
        h.update((Path(path) / name).read_bytes())
    return h.hexdigest()[:16]


def load_flow_sampler(path: Path, device: str = "cpu") -> FlowSampler:
    """Load a ``train-base`` checkpoint; a config that does not match the weights is refused by name."""
    path = Path(path)
    raw = read_config(path, CONFIG_NAME, "a sampler checkpoint", "eqrl train-base")
    try:
        cfg = FlowConfig(**raw)
    except TypeError as e:
        raise EqrlError(path / CONFIG_NAME, f"not a valid sampler config ({e})") from None
    for name in ("obs_dim", "action_dim", "horizon", "hidden", "layers", "tau_embed"):
        v = getattr(cfg, name)
        if not isinstance(v, int) or isinstance(v, bool) or v < 1:
            raise EqrlError(path / CONFIG_NAME, f"{name} is {v!r}; expected an integer >= 1")
    if cfg.latent not in ("tiled", "full"):
        raise EqrlError(path / CONFIG_NAME, f"latent is {cfg.latent!r}; expected tiled or full")
    if cfg.predict not in PREDICT:
        raise EqrlError(path / CONFIG_NAME, f"predict is {cfg.predict!r}; expected {' or '.join(PREDICT)}")
    for name in (WEIGHTS_NAME, NORM_NAME):
        if not (path / name).is_file():
            raise EqrlError(path / name, "missing from the sampler checkpoint")
    net = VelocityNet(cfg)
    state = match_state_dict(net.state_dict(), load_tensors(path / WEIGHTS_NAME), path / WEIGHTS_NAME, CONFIG_NAME)
    net.load_state_dict(state)
    n = load_tensors(path / NORM_NAME)
    for key in ("obs_mean", "obs_std", "act_mean", "act_std"):
        if key not in n:
            raise EqrlError(path / NORM_NAME, f"tensor {key!r} missing; not a normalization file")
    norm = Normalizer(n["obs_mean"], n["obs_std"], n["act_mean"], n["act_std"])
    return FlowSampler(cfg, net, norm, device=device, sampler_id=checkpoint_id(path))


def check_store_matches(cfg: FlowConfig, store, sampler_path: Path | str) -> None:
    """Refuse a store whose state/action features differ from those the sampler was trained on, by name."""
    for key, dim in (("observation.state", cfg.obs_dim), ("action", cfg.action_dim)):
        have = int(store.manifest["features"][key]["shape"][0])
        if have != dim:
            raise EqrlError(sampler_path, f"sampler expects {key} of width {dim}, store {store.path} has {have}")
