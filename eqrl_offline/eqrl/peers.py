"""Training-free peers that spend more samples per query instead of a learned schedule. Both draw N chunks at K steps
from N Gaussian latents (one batched sampler call, N·K NFE per query) and differ in what they do with them:

- :class:`BidSchedule` (bidirectional decoding, Liu et al., ICLR 2025; its backward-coherence criterion): execute the
  sample closest to what the previous chunk planned for the same steps,
      b* = argmin_b  Σ_{t < m} ‖a_b[t] − a_prev[C_prev + t]‖²,   m = min(H − C_prev, H)
  (the first query, with nothing planned, takes sample 0); C is fixed.
- :class:`AacSchedule` (adaptive action chunking from the spread of sampled chunks, AAC-style): with
  σ²(t) = mean over action dims of the variance across the N samples at step t, execute sample 0 for
      C = clip(max{c : σ²(t) ≤ τ for every t < c}, C_min, C_max),
  short chunks where the samples disagree (a mode choice ahead), long ones where they agree.

- :class:`DvacSchedule` (denoising-variance adaptive chunking, DVAC-style): one chunk at K steps, no extra samples.
  With Â_i the sampler's clean-chunk estimate at denoising step i (``FrozenSampler.sample_trace``; Â_{K−1} is the
  chunk) and σ²(t) the mean over action dims of the variance of Â_{K−M}[t], ..., Â_{K−1}[t] (the last M steps),
      C = clip(max{c : σ²(t) ≤ τ for every t < c}, C_min, C_max):
  execute for as long as the last denoising steps agree on the actions; K NFE per query.

The elastic loop (``sim/elastic_loop.py``) asks ``decide`` for the N latents of every env (the rows repeated N times),
samples them, and lets ``pick`` choose each env's chunk and C. The NFE a query spends is ``samples`` × K.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from eqrl_offline.eqrl.policy import FixedSchedule, QueryDecision
from eqrl_offline.errors import EqrlError


def backward_coherence(chunks: np.ndarray, prev: list[np.ndarray | None]) -> np.ndarray:
    """Σ_t ‖a_b[t] − prev[t]‖² over the overlap, per env and sample: (B, N) (0 where nothing was planned)."""
    b, n, h, _ = chunks.shape
    cost = np.zeros((b, n))
    for i, rem in enumerate(prev):
        if rem is None or len(rem) == 0:
            continue
        m = min(len(rem), h)
        cost[i] = ((chunks[i, :, :m] - rem[None, :m]) ** 2).sum(axis=(1, 2))
    return cost


def agreement_length(chunks: np.ndarray, tau: float) -> np.ndarray:
    """max{c : σ²(t) ≤ τ for every t < c} per env, σ²(t) the mean over action dims of the across-sample variance."""
    var = chunks.var(axis=1).mean(axis=-1)  # (B, H)
    over = var > tau
    first = np.where(over.any(axis=1), over.argmax(axis=1), var.shape[1])
    return first


def _check_length_rule(kind: str, tau: float, c_min: int, c_max: int) -> None:
    if not (tau > 0 and 1 <= c_min <= c_max):
        raise EqrlError("--method", f"{kind} needs tau > 0 and 1 <= C_min <= C_max, got {tau}, {c_min}, {c_max}")


@dataclass
class BidSchedule:
    samples: int
    K: int
    C: int
    sampler: object = None
    name: str = ""

    def __post_init__(self):
        if self.samples < 2:
            raise EqrlError("--method", f"bid needs at least 2 samples, got {self.samples}")
        self._base = FixedSchedule(self.K, self.C, "gaussian", self.sampler)

    def decide(self, obs: np.ndarray, rng: np.random.Generator) -> QueryDecision:
        return self._base.decide(obs, rng)

    def pick(self, chunks: np.ndarray, prev: list[np.ndarray | None]) -> tuple[np.ndarray, np.ndarray]:
        return backward_coherence(chunks, prev).argmin(axis=1), np.full(len(chunks), self.C)


@dataclass
class AacSchedule:
    samples: int
    K: int
    tau: float
    c_min: int = 5
    c_max: int = 40
    sampler: object = None
    name: str = ""

    def __post_init__(self):
        if self.samples < 2:
            raise EqrlError("--method", f"aac needs at least 2 samples, got {self.samples}")
        _check_length_rule("aac", self.tau, self.c_min, self.c_max)
        self._base = FixedSchedule(self.K, self.c_max, "gaussian", self.sampler)

    def decide(self, obs: np.ndarray, rng: np.random.Generator) -> QueryDecision:
        return self._base.decide(obs, rng)

    def pick(self, chunks: np.ndarray, prev: list[np.ndarray | None]) -> tuple[np.ndarray, np.ndarray]:
        c = np.clip(agreement_length(chunks, self.tau), self.c_min, self.c_max)
        return np.zeros(len(chunks), dtype=int), c


@dataclass
class DvacSchedule:
    K: int
    last: int
    tau: float
    c_min: int = 5
    c_max: int = 40
    sampler: object = None
    name: str = ""
    samples = 1

    def __post_init__(self):
        if not 2 <= self.last <= self.K:
            raise EqrlError("--method", f"dvac needs 2 <= M <= K (the last M denoising steps), got M = {self.last}, K = {self.K}")
        _check_length_rule("dvac", self.tau, self.c_min, self.c_max)
        if self.sampler is not None and not getattr(self.sampler, "supports_trace", False):
            raise EqrlError("--method", f"dvac reads the denoising steps, which {type(self.sampler).__name__} does not "
                                        "expose (the built-in flow sampler, LeRobot's DDIM diffusion policy, π0, π0.5 and SmolVLA do)")
        self._base = FixedSchedule(self.K, self.c_max, "gaussian", self.sampler)

    @property
    def trace_steps(self) -> int:
        return self.last

    def decide(self, obs: np.ndarray, rng: np.random.Generator) -> QueryDecision:
        return self._base.decide(obs, rng)

    def chunk_length(self, estimates: np.ndarray) -> np.ndarray:
        """(B, K, H, A) clean-chunk estimates -> C per env from the spread of the last M of them."""
        c = agreement_length(estimates[:, -self.last:], self.tau)
        return np.clip(c, self.c_min, self.c_max)
