"""A privileged schedule: (K, C) from the task's phase as the simulator's own state tells it, not from a learned signal.

It answers the question a learned allocator presupposes (criterion (e) of ``reports/testbed.md``): is there a
non-uniform schedule that beats every uniform cell at no more NFE? If a schedule that *knows* where the hard part of
the task is cannot, no difficulty signal can. The phase is the carried point's position along the task's axis of
progress and place (for the wall tasks: where the hand or the held object is against the wall); in the critical
phase the query gets the critical cell (K_a, C_a), elsewhere the free cell (K_b, C_b). Nothing here imports the
simulator: the task's rule (a function of the observation) comes from ``sim/strategies.py``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from eqrl_offline.eqrl.policy import QueryDecision


@dataclass
class PhaseSchedule:
    """(K, C) = (K_a, C_a) where ``is_critical(obs)`` holds, else (K_b, C_b); w ~ N(0, I) or w = 0 for every query.

    s(o) is 1 in the critical phase and 0 outside, so a log shows where the compute went."""

    critical: tuple[int, int]
    free: tuple[int, int]
    is_critical: Callable[[np.ndarray], np.ndarray]
    latent: str = "gaussian"
    sampler: object | None = None
    name: str = ""

    def decide(self, obs: np.ndarray, rng: np.random.Generator) -> QueryDecision:
        b = obs.shape[0]
        hard = np.asarray(self.is_critical(np.asarray(obs)), dtype=bool).reshape(b)
        w = self.sampler.gaussian_latent(rng, b) if self.latent == "gaussian" else self.sampler.zero_latent(b)
        k = np.where(hard, self.critical[0], self.free[0])
        c = np.where(hard, self.critical[1], self.free[1])
        return QueryDecision(w=w, K=k, C=c, s=hard.astype(np.float64), q_std=np.zeros(b))
