"""Camera frames of a LeRobot env only at the steps whose observation a policy reads.

LeRobot's image envs render at every step: gym-aloha's task renders three 480 × 640 cameras (``top``, ``angle``,
``vis``) in every observation and its env keeps ``top``; LeRobot's Meta-World env renders its camera in every
``_format_raw_obs``. The elastic loop reads frames only at query steps (every C-th step, and after a reset), so
:class:`LazyFrames` patches one env instance to render only when ``needed`` is set, and to put a blank frame of the
same shape in every other observation (the loop never hands it to a policy: ``LeRobotSimEnv.policy_inputs`` refuses
it). When a frame is needed it is the one LeRobot's own path renders: the same camera, size and flips (for ALOHA only
``top``, the one gym-aloha's env keeps). Envs of other types render as they always do.
"""

from __future__ import annotations

import collections

import numpy as np

LAZY_TYPES = ("aloha", "metaworld")


class LazyFrames:
    """Renders of ``inner`` (the gym env under LeRobot's vector env) only while ``needed``; ``fresh`` says whether the
    last observation carries a real frame."""

    def __init__(self, inner, env_type: str):
        self.needed, self.fresh = True, True
        self._blank: dict[str, np.ndarray] = {}
        if env_type == "aloha":
            self._patch_aloha(inner)
        elif env_type == "metaworld":
            self._patch_metaworld(inner)
        else:
            raise ValueError(f"no lazy rendering for {env_type!r}")

    def _blank_like(self, key: str, frame: np.ndarray | None, shape: tuple[int, ...]) -> np.ndarray:
        if frame is not None:
            self._blank.setdefault(key, np.zeros_like(frame))
        return self._blank.get(key, np.zeros(shape, np.uint8))

    def _patch_aloha(self, inner) -> None:
        task = inner._env.task

        def get_observation(physics):
            obs = collections.OrderedDict(qpos=task.get_qpos(physics), qvel=task.get_qvel(physics),
                                          env_state=task.get_env_state(physics))
            top = physics.render(height=480, width=640, camera_id="top") if self.needed else None
            obs["images"] = {"top": top if top is not None else self._blank_like("top", None, (480, 640, 3))}
            if top is not None:
                self._blank_like("top", top, top.shape)
            self.fresh = self.needed
            return obs

        task.get_observation = get_observation

    def _patch_metaworld(self, inner) -> None:
        original = inner._format_raw_obs

        def format_raw_obs(raw_obs):
            if self.needed or inner._env is None:
                out = original(raw_obs)
                self._blank_like("pixels", out.get("pixels"), (480, 480, 3))
                self.fresh = True
                return out
            out = {"pixels": self._blank_like("pixels", None, (480, 480, 3)).copy()}
            if inner.obs_type == "pixels_agent_pos":
                out["agent_pos"] = raw_obs[:4]
            self.fresh = False
            return out

        inner._format_raw_obs = format_raw_obs
