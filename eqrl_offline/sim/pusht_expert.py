"""A scripted pusher for gym-pusht's PushT, acting on the observation LeRobot's env gives a state policy.

Observation (``environment_state_agent_pos``): the agent's position (2), then the T block's 8 keypoints (16), in
pixels. The block's pose (x, y, θ) is the rigid fit (Kabsch) of the T's keypoints in its own frame to the observed
ones; the goal pose is the env's fixed (256, 256, π/4). Each step the expert moves the agent (at most ``step`` px)
either to a stage point behind the block's centre of mass on the line to the goal's, going around the block when the
straight path crosses it, or, from there, through the centre of mass towards the goal; once the centres are within
12 px it pushes one end of the T's bar to turn the block. Its best reward in an episode (coverage / 0.95, clipped)
averages 0.66 over ``datasets/lerobot-pusht``'s 100 episodes, and it reaches the env's success (95 % coverage) in 3:
a purposeful but imprecise demonstrator.
"""

from __future__ import annotations

import numpy as np

GOAL = np.array([256.0, 256.0, np.pi / 4])
COG = np.array([0.0, 45.0])  # the T's centre of mass in its frame (gym-pusht's add_tee, scale 30)


def _rot(t: float) -> np.ndarray:
    c, s = np.cos(t), np.sin(t)
    return np.array([[c, -s], [s, c]])


def local_keypoints() -> np.ndarray:
    """The 8 keypoints of the T at pose (0, 0, 0), in gym-pusht's own order."""
    import pymunk
    from gym_pusht.envs.pusht import PushTEnv

    _, shapes = PushTEnv.add_tee(pymunk.Space(), (0, 0), 0)
    return PushTEnv.get_keypoints(shapes)


def block_pose(keypoints: np.ndarray, local: np.ndarray) -> tuple[np.ndarray, float]:
    """The rigid transform (position, angle) that takes ``local`` onto ``keypoints`` (8, 2), least squares."""
    mu_l, mu_k = local.mean(0), keypoints.mean(0)
    h = (local - mu_l).T @ (keypoints - mu_k)
    angle = float(np.arctan2(h[0, 1] - h[1, 0], h[0, 0] + h[1, 1]))
    return mu_k - _rot(angle) @ mu_l, angle


class PushTExpert:
    """``act(obs)`` -> the agent's next target position (2,) in [0, 512]."""

    mode = None  # no discrete modes (``eqrl record`` records them when an expert has them)
    wait = 0

    def __init__(self, step: float = 18.0):
        self.step = step
        self.local = local_keypoints()
        self.pushing = False

    def start_episode(self) -> None:
        self.pushing = False

    def act(self, obs: np.ndarray) -> np.ndarray:
        agent = np.asarray(obs[:2], dtype=np.float64)
        pos, angle = block_pose(np.asarray(obs[2:18], dtype=np.float64).reshape(8, 2), self.local)
        c = pos + _rot(angle) @ COG
        g = GOAL[:2] + _rot(GOAL[2]) @ COG
        e = g - c
        dist = float(np.linalg.norm(e))
        turn = (GOAL[2] - angle + np.pi) % (2 * np.pi) - np.pi
        if dist > 12 or abs(turn) < 0.08:
            d = e / max(dist, 1e-6)
            stage, push = c - 75 * d, c + 10 * d
        else:  # push one end of the bar: +y in the block's frame turns it by +θ at the right end, -θ at the left
            side = 55.0 if turn > 0 else -55.0
            stage, push = pos + _rot(angle) @ np.array([side, -32.0]), pos + _rot(angle) @ np.array([side, 12.0])
        if np.linalg.norm(stage - agent) < 12 or self.pushing:
            self.pushing = np.linalg.norm(push - agent) > 8 and np.linalg.norm(stage - agent) < 60
            target = push
        else:
            self.pushing = False
            target = self._around(agent, stage, c)
        delta = target - agent
        n = float(np.linalg.norm(delta))
        if n > self.step:
            delta *= self.step / n
        return np.clip(agent + delta, 0.0, 512.0)

    @staticmethod
    def _around(agent: np.ndarray, stage: np.ndarray, c: np.ndarray) -> np.ndarray:
        """The stage point, or a point beside the block when the straight path to it passes within 80 px of c."""
        seg = stage - agent
        length = float(np.linalg.norm(seg))
        if length <= 1:
            return stage
        t = float(np.clip(np.dot(c - agent, seg) / length**2, 0.0, 1.0))
        if np.linalg.norm(c - (agent + t * seg)) >= 80:
            return stage
        perp = np.array([-seg[1], seg[0]]) / length
        side = 1.0 if np.dot(agent - c, perp) >= 0 else -1.0
        detour = c + side * 100 * perp
        return stage if np.linalg.norm(detour - agent) < 15 else detour
