"""Meta-World v3 environments and their scripted experts, made noisy and multimodal on request.

Seeding: an episode with seed ``s`` calls ``env.unwrapped.seed(s)`` then ``reset()``; the initial object
and goal positions are then a pure function of ``s`` (Meta-World ignores ``reset(seed=...)``).
Recording uses seeds ``seed + i``; evaluation uses held-out seeds from :data:`EVAL_SEED_BASE` upward.
"""

from __future__ import annotations

import os
import warnings
from dataclasses import dataclass

import numpy as np

from eqrl_offline.errors import EqrlError

EVAL_SEED_BASE = 1_000_000  # held-out evaluation seeds start here; recording seeds stay far below
CONTROL_HZ = 80.0  # Meta-World v3: frame_skip 5 x timestep 0.0025 s


def parse_sim(spec: str, flag: str = "--sim") -> tuple[str, str]:
    """``"metaworld:peg-insert-side-v3"`` -> ("metaworld", "peg-insert-side-v3"); the -v3 suffix is optional."""
    if ":" not in spec:
        raise EqrlError(flag, f"{spec!r} is not of the form SIM:TASK, e.g. metaworld:peg-insert-side-v3")
    sim, task = spec.split(":", 1)
    if sim == "metaworld" and not task.endswith("-v3"):
        task = f"{task}-v3"
    if sim not in ("metaworld", "aloha"):
        raise EqrlError(flag, f"simulator {sim!r} is unknown; expected metaworld or aloha")
    return sim, task


def make_metaworld(task: str):
    """A Meta-World v3 MT1 env for ``task`` (39-d state, 4-d action in [-1, 1])."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    import gymnasium as gym
    import metaworld  # noqa: F401  (registers the Meta-World/ ids)
    from metaworld.policies import ENV_POLICY_MAP

    if task not in ENV_POLICY_MAP:
        raise EqrlError("--sim", f"Meta-World task {task!r} has no scripted expert; known tasks include {', '.join(sorted(ENV_POLICY_MAP)[:5])}, ...")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return gym.make("Meta-World/MT1", env_name=task, seed=0, disable_env_checker=True)


def reset_seeded(env, seed: int) -> np.ndarray:
    env.unwrapped.seed(int(seed))
    obs, _ = env.reset()
    return np.asarray(obs, dtype=np.float64)


@dataclass
class ExpertNoise:
    """How the scripted expert is made human-like.

    action_noise: std of Gaussian noise added to every executed action (recorded as executed).
    via_offset:   half-width of a per-episode random via-point offset (action units) added to the xyz
                  command during the first ``via_steps`` steps, decaying linearly: the arm takes a detour
                  whose direction differs per episode, so demonstrations are multimodal.
    via_steps:    (min, max) duration of that detour, drawn per episode.
    """

    action_noise: float = 0.0
    via_offset: float = 0.0
    via_steps: tuple[int, int] = (10, 40)


class NoisyExpert:
    """Meta-World's scripted policy for ``task`` with per-episode randomized strategy and action noise."""

    def __init__(self, task: str, noise: ExpertNoise, rng: np.random.Generator):
        from metaworld.policies import ENV_POLICY_MAP

        self.policy = ENV_POLICY_MAP[task]()
        self.noise = noise
        self.rng = rng
        self.offset = np.zeros(3)
        self.duration = 1
        self.t = 0

    def start_episode(self) -> None:
        n = self.noise
        self.offset = self.rng.uniform(-n.via_offset, n.via_offset, size=3) if n.via_offset > 0 else np.zeros(3)
        lo, hi = n.via_steps
        self.duration = int(self.rng.integers(lo, hi + 1))
        self.t = 0

    def act(self, obs: np.ndarray) -> np.ndarray:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            a = np.asarray(self.policy.get_action(obs), dtype=np.float64)
        if self.t < self.duration:
            a[:3] += self.offset * (1.0 - self.t / self.duration)
        if self.noise.action_noise > 0:
            a = a + self.rng.normal(0.0, self.noise.action_noise, size=a.shape)
        self.t += 1
        return np.clip(a, -1.0, 1.0)
