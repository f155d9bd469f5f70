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
from eqrl_offline.sim.tasks import base_task, task_variant

EVAL_SEED_BASE = 1_000_000  # held-out evaluation seeds start here; recording seeds stay far below
CONTROL_HZ = 80.0  # Meta-World v3: frame_skip 5 x timestep 0.0025 s
OBS_DIM = 39  # Meta-World v3 observation: hand (3), gripper (1), two objects (14), the previous frame of those (18), goal (3)


def make_metaworld(task: str):
    """A Meta-World v3 MT1 env for ``task`` (39-d state, 4-d action in [-1, 1]).

    ``<wall task>-strict-v3`` (e.g. ``reach-wall-strict-v3``) is the same scene and reward where success also needs
    a collision-free run: the episode fails and ends the first time the robot or the object touches the wall.
    """
    os.environ.setdefault("MUJOCO_GL", "egl")
    import gymnasium as gym
    import metaworld  # noqa: F401  (registers the Meta-World/ ids)
    from metaworld.policies import ENV_POLICY_MAP

    name = base_task(task)
    variant, params = task_variant(task)
    if set(params) - {"act_noise"} and name != "reach-wall-v3":  # the route and start changes are reach-wall's
        raise EqrlError("--sim", f"{task!r}: the {variant} variant is defined for reach-wall only (noisy: every wall task)")
    if name not in ENV_POLICY_MAP:
        raise EqrlError("--sim", f"Meta-World task {task!r} has no scripted expert; known tasks include {', '.join(sorted(ENV_POLICY_MAP)[:5])}, ...")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        env = gym.make("Meta-World/MT1", env_name=name, seed=0, disable_env_checker=True)
    if name != task:
        if "hand_init_y" in params:
            hand = np.array(env.unwrapped.hand_init_pos, dtype=np.float64)
            hand[1] = params["hand_init_y"]
            env.unwrapped.hand_init_pos = hand
        env = _wall_contact_fails(env)
        if params.get("act_noise"):
            env = ActuationNoise(env, float(params["act_noise"]))
    return env


def metaworld_only(cfg, why: str) -> None:
    """Refuse a recording's options that shape eqrl's own Meta-World data (``--state-dims``, the expert's noise) on
    another simulator; ``why`` says what that one records instead."""
    for flag, value in (("--state-dims", cfg.state_dims), ("--action-noise", cfg.noise.action_noise or None),
                        ("--via-offset", cfg.noise.via_offset or None)):
        if value is not None:
            raise EqrlError(flag, why)


class ActuationNoise:
    """The robot's actuation is noisy: every executed action gets N(0, std²) added per dimension (clipped to the
    action box), from a generator seeded by the episode's env seed (``reset_seeded``), so an episode repeats exactly.
    An open-loop chunk cannot correct the drift; a fresh query can."""

    def __init__(self, env, std: float):
        self.env, self.std = env, std
        self.rng = np.random.default_rng(0)
        self.unwrapped = env.unwrapped

    def seed_noise(self, seed: int) -> None:
        self.rng = np.random.default_rng([int(seed), 7919])

    def reset(self, **kw):
        return self.env.reset(**kw)

    def step(self, action):
        a = np.asarray(action, dtype=np.float64)
        return self.env.step(np.clip(a + self.std * self.rng.standard_normal(a.shape), -1.0, 1.0))

    def __getattr__(self, name):
        return getattr(self.env, name)

    def close(self) -> None:
        self.env.close()


def _wall_contact_fails(env):
    import gymnasium as gym

    class WallContactFails(gym.Wrapper):
        """A wall task where touching the wall fails: ``info["success"]`` is 0 from the first contact of the wall
        with any body but the table, and the step returns ``truncated=True`` (the outcome is decided)."""

        def __init__(self, env):
            super().__init__(env)
            model = env.unwrapped.model
            self.geom_body = np.asarray(model.geom_bodyid)
            self.wall = model.body("wall").id
            self.touched = False

        def reset(self, **kw):
            self.touched = False
            return self.env.reset(**kw)

        def _touching(self) -> bool:
            con = self.env.unwrapped.data.contact
            b1, b2 = self.geom_body[con.geom1], self.geom_body[con.geom2]
            other = np.where(b1 == self.wall, b2, np.where(b2 == self.wall, b1, 0))
            return bool(np.any((other != 0) & (other != self.wall)))

        def step(self, action):
            obs, reward, terminated, truncated, info = self.env.step(action)
            self.touched = self.touched or self._touching()
            if self.touched:
                info = {**info, "success": 0.0, "wall_contact": 1.0}
                truncated = True
            return obs, reward, terminated, truncated, info

    return WallContactFails(env)


def reset_seeded(env, seed: int) -> np.ndarray:
    env.unwrapped.seed(int(seed))
    e = env
    while e is not None:  # an actuation-noise variant draws its episode's noise from the same seed
        if isinstance(e, ActuationNoise):
            e.seed_noise(seed)
        e = e.__dict__.get("env")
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
    """Meta-World's scripted policy for ``task`` with per-episode randomized strategy and action noise.

    ``strategy`` (see :mod:`eqrl_offline.sim.strategies`) replaces Meta-World's expert by one with discrete modes;
    each episode draws its mode uniformly from ``rng`` (after the via-point draws), and ``mode`` names it.
    """

    def __init__(self, task: str, noise: ExpertNoise, rng: np.random.Generator, strategy: str | None = None):
        from metaworld.policies import ENV_POLICY_MAP

        self.noise = noise
        self.rng = rng
        self.offset = np.zeros(3)
        self.duration = 1
        self.t = 0
        self.strategy = strategy
        self.mode: str | None = None
        self.wait = 0
        if strategy is None:
            self.policy = ENV_POLICY_MAP[base_task(task)]()
        else:
            from eqrl_offline.sim.strategies import STRATEGIES, WallSideExpert

            self.modes = STRATEGIES[strategy]
            self.policy = WallSideExpert(task)

    def start_episode(self) -> None:
        n = self.noise
        self.offset = self.rng.uniform(-n.via_offset, n.via_offset, size=3) if n.via_offset > 0 else np.zeros(3)
        lo, hi = n.via_steps
        self.duration = int(self.rng.integers(lo, hi + 1))
        self.t = 0
        if self.strategy is not None:
            m = int(self.rng.integers(len(self.modes)))
            self.mode = self.modes[m]
            self.wait = int(self.rng.integers(0, 21))
            self.policy.start_episode(m, self.wait)

    def _base_action(self, obs: np.ndarray) -> np.ndarray:
        if self.strategy is not None:
            return np.asarray(self.policy.act(obs), dtype=np.float64)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return np.asarray(self.policy.get_action(obs), dtype=np.float64)

    def act(self, obs: np.ndarray) -> np.ndarray:
        a = self._base_action(obs)
        if self.t < self.duration:
            a[:3] += self.offset * (1.0 - self.t / self.duration)
        if self.noise.action_noise > 0:
            a = a + self.rng.normal(0.0, self.noise.action_noise, size=a.shape)
        self.t += 1
        return np.clip(a, -1.0, 1.0)
