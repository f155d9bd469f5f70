"""The frozen sampler interface A = Π_θ^K(x; w) (paper §3.1, "Flow-based VLA models").

A frozen sampler maps an observation batch, a controllable latent w and a step budget K to an action
chunk A = (a^0, ..., a^{H-1}) in the dataset's action units. It is deterministic given w (no hidden RNG),
runs batched under ``torch.no_grad``, and counts NFE (K network evaluations per query).
"""

from __future__ import annotations

import time
from abc import ABC, abstractmethod
from collections.abc import Callable

import numpy as np
import torch

from eqrl_offline.data.inputs import Inputs, InputSpec, check_against


class FrozenSampler(ABC):
    """Abstract frozen action generator F(o, w, K) -> (B, H, A).

    Attributes:
        horizon: H, actions per generated chunk.
        action_dim: A, width of one action.
        latent_shape: shape of w for one query (without the batch dimension).
        nfe: total network function evaluations so far (K per query, per batch row).
        sampler_id: a string that identifies the weights and config (used for provenance and refusals).
        input_spec: the camera frames and task string it takes beside the state rows (none for a state policy).
    """

    horizon: int
    action_dim: int
    latent_shape: tuple[int, ...]
    obs_dim: int
    sampler_id: str
    device: torch.device
    input_spec: InputSpec = InputSpec()

    def __init__(self) -> None:
        self.nfe = 0
        self.queries = 0

    @abstractmethod
    def _generate(self, obs: torch.Tensor, w: torch.Tensor, k: int, inputs: Inputs | None = None) -> torch.Tensor:
        """(B, obs_dim), (B, *latent_shape), K, the frames / task of those rows -> (B, H, A) in action units."""

    def _generate_trace(self, obs: torch.Tensor, w: torch.Tensor, k: int,
                        inputs: Inputs | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """The chunk and the sampler's estimate of the clean chunk at each of its K denoising steps, (B, K, H, A),
        in action units (the last estimate is the chunk). Only samplers with ``supports_trace`` implement it."""
        raise NotImplementedError(f"{type(self).__name__} does not expose its denoising steps")

    supports_trace: bool = False

    def sample(self, obs: np.ndarray | torch.Tensor, w: np.ndarray | torch.Tensor, k: int,
               inputs: Inputs | None = None) -> np.ndarray:
        """Generate one chunk per row with K denoising steps from latent w. Deterministic given (obs, inputs, w, K).

        ``inputs`` are the rows' camera frames and task strings when the policy takes them (``input_spec``)."""
        obs_t, w_t = self._checked(obs, w, k, inputs)
        with torch.no_grad():
            out = self._generate(obs_t, w_t, int(k), inputs) if not self.input_spec.empty else self._generate(obs_t, w_t, int(k))
        self._count(k, obs_t.shape[0])
        return out.float().cpu().numpy()

    def sample_trace(self, obs: np.ndarray | torch.Tensor, w: np.ndarray | torch.Tensor, k: int,
                     inputs: Inputs | None = None) -> tuple[np.ndarray, np.ndarray]:
        """As :meth:`sample`, and beside the chunk (B, H, A) the clean-chunk estimates of every denoising step
        (B, K, H, A): what a denoising-variance rule (DVAC, ``eqrl/peers.py``) reads. Same NFE as ``sample``."""
        if not self.supports_trace:
            raise NotImplementedError(f"{type(self).__name__} does not expose its denoising steps")
        obs_t, w_t = self._checked(obs, w, k, inputs)
        with torch.no_grad():
            out, est = self._generate_trace(obs_t, w_t, int(k), inputs)
        self._count(k, obs_t.shape[0])
        return out.float().cpu().numpy(), est.float().cpu().numpy()

    def _count(self, k: int, rows: int) -> None:
        self.nfe += int(k) * rows
        self.queries += rows

    def _checked(self, obs, w, k: int, inputs: Inputs | None) -> tuple[torch.Tensor, torch.Tensor]:
        if int(k) < 1:
            raise ValueError(f"K must be >= 1, got {k}")
        obs_t = torch.as_tensor(np.asarray(obs, dtype=np.float32), device=self.device)
        w_t = torch.as_tensor(np.asarray(w, dtype=np.float32), device=self.device)
        if obs_t.ndim != 2 or obs_t.shape[1] != self.obs_dim:
            raise ValueError(f"obs batch has shape {tuple(obs_t.shape)}; expected (B, {self.obs_dim})")
        if tuple(w_t.shape[1:]) != tuple(self.latent_shape) or w_t.shape[0] != obs_t.shape[0]:
            raise ValueError(f"w has shape {tuple(w_t.shape)}; expected ({obs_t.shape[0]}, {', '.join(map(str, self.latent_shape))})")
        check_against(self.input_spec, inputs, obs_t.shape[0])
        return obs_t, w_t

    def gaussian_latent(self, rng: np.random.Generator, batch: int) -> np.ndarray:
        """w ~ N(0, I) of ``latent_shape``, drawn from an explicit generator (the base policy's own prior)."""
        return rng.standard_normal((batch, *self.latent_shape)).astype(np.float32)

    def zero_latent(self, batch: int) -> np.ndarray:
        return np.zeros((batch, *self.latent_shape), dtype=np.float32)


def tile_latent(w: torch.Tensor, horizon: int) -> torch.Tensor:
    """DSRL-π0 latent convention: one noise vector per query, (B, D) -> (B, H, D) repeated over the chunk."""
    return w.unsqueeze(1).expand(w.shape[0], horizon, w.shape[-1])


def sample_by_k(sampler: FrozenSampler, obs: np.ndarray, w: np.ndarray, ks: np.ndarray,
                on_call: Callable[[np.ndarray, float], None] | None = None, inputs: Inputs | None = None) -> np.ndarray:
    """Chunks for a batch of queries with per-row K: one batched sampler call per distinct K (``inputs``, the rows'
    frames and task strings, split with them).

    ``on_call(idx, seconds)`` is told which rows each call served and its wall time (latency logging)."""
    ks = np.asarray(ks)
    w = np.asarray(w, dtype=np.float32).reshape(len(obs), *sampler.latent_shape)
    chunks = np.empty((len(obs), sampler.horizon, sampler.action_dim), np.float32)
    for k in np.unique(ks):
        idx = np.flatnonzero(ks == k)
        t0 = time.perf_counter()
        chunks[idx] = sampler.sample(obs[idx], w[idx], int(k), inputs.take(idx) if inputs is not None else None)
        if on_call is not None:
            on_call(idx, time.perf_counter() - t0)
    return chunks
