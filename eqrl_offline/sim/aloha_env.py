"""ALOHA transfer-cube and insertion (gym-aloha's bimanual ViperX scenes) with joint state, no per-step rendering.

gym-aloha's task renders three 640×480 cameras in every ``get_observation`` (about 5 steps/s here) and its
gym wrapper has no state-only mode, so this module builds the same dm_control ``Environment`` from
gym-aloha's assets with a task whose observation is joint state only:
    observation = [qpos (14), object poses]   (the sampler's obs rows: state then environment_state)
                  transfer-cube: box pose (7); insertion: peg pose (7), socket pose (7)
    action      = 14 joint targets, as gym-aloha;  success = reward == 4 (transfer-cube: the cube held by the left
                  gripper, off the table; insertion: the peg touches the socket's pin)
Seeding: the object poses of an episode with seed s are gym-aloha's ``sample_box_pose(s)`` /
``sample_insertion_pose(s)``. ``unwrapped.model`` / ``.data`` are the raw MuJoCo structs (for cameras).
"""

from __future__ import annotations

import numpy as np

from eqrl_offline.errors import EqrlError

ALOHA_TASKS = ("transfer-cube", "insertion")
ALOHA_SCENES = {"transfer-cube": "bimanual_viperx_transfer_cube.xml", "insertion": "bimanual_viperx_insertion.xml"}
OBJECT_DIMS = {"transfer-cube": 7, "insertion": 14}
ALOHA_HZ = 50.0
ALOHA_MAX_STEPS = 400


def check_aloha() -> None:
    try:
        import dm_control  # noqa: F401
        import gym_aloha  # noqa: F401
    except ImportError as e:
        raise EqrlError("--sim", f"aloha needs the 'aloha' extra (pip install 'eqrl-offline[aloha]'): {e}") from None


def check_task(task: str, flag: str = "--sim") -> None:
    if task not in ALOHA_TASKS:
        raise EqrlError(flag, f"aloha task {task!r} is not supported; expected one of {', '.join(ALOHA_TASKS)}")


class AlohaStateEnv:
    """A gym-like step/reset over dm_control physics, returning joint state and a success flag."""

    def __init__(self, task: str = "transfer-cube"):
        check_task(task)
        check_aloha()
        from dm_control import mujoco
        from dm_control.rl import control
        from gym_aloha.constants import ASSETS_DIR, DT
        from gym_aloha.tasks.sim import InsertionTask, TransferCubeTask

        base = InsertionTask if task == "insertion" else TransferCubeTask

        class StateOnly(base):
            def get_observation(self, physics):
                return {"qpos": self.get_qpos(physics), "env_state": self.get_env_state(physics)}

        self.task = task
        self.physics = mujoco.Physics.from_xml_path(str(ASSETS_DIR / ALOHA_SCENES[task]))
        self._env = control.Environment(self.physics, StateOnly(), float("inf"), control_timestep=DT,
                                        n_sub_steps=None, flat_observation=False)
        self.obs_dim, self.action_dim = 14 + OBJECT_DIMS[task], 14

    @property
    def unwrapped(self):
        """``.model`` and ``.data``: the raw MuJoCo structs, as a gymnasium MuJoCo env has them (``CameraRig``)."""
        from types import SimpleNamespace

        return SimpleNamespace(model=self.physics.model.ptr, data=self.physics.data.ptr)

    @staticmethod
    def _obs(ts) -> np.ndarray:
        return np.concatenate([ts.observation["qpos"], ts.observation["env_state"]]).astype(np.float64)

    def reset_seeded(self, seed: int) -> np.ndarray:
        from gym_aloha.tasks import sim
        from gym_aloha.utils import sample_box_pose, sample_insertion_pose

        s = int(seed) % (2**32)
        sim.BOX_POSE[0] = np.concatenate(sample_insertion_pose(s)) if self.task == "insertion" else sample_box_pose(s)
        return self._obs(self._env.reset())

    def step(self, action):
        ts = self._env.step(np.asarray(action, dtype=np.float64))
        success = ts.reward == 4
        return self._obs(ts), float(ts.reward), bool(success), False, {"success": float(success)}

    def close(self) -> None:
        pass


def make_aloha(task: str) -> AlohaStateEnv:
    return AlohaStateEnv(task)


def reset_aloha(env: AlohaStateEnv, seed: int) -> np.ndarray:
    return env.reset_seeded(seed)
