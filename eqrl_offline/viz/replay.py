"""Scene-camera frames of an evaluated sim episode, made after the fact by replaying it.

An eval log keeps each step's state and executed action, and the env seed of its episode. A Meta-World episode is
deterministic given both (the actuation noise of a ``-noisy`` task is drawn from the same seed), so resetting the
task's env with that seed and stepping the logged actions passes through the logged states again; the camera is
rendered offscreen along the way. Every replayed state is checked against the logged one, so a frame is never shown
for a state the policy did not see: the log keeps float32 actions, whose rounding can compound in contact, and where the
replay leaves the log by more than ``STATE_ATOL`` the frames stop.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from eqrl_offline.errors import EqrlError

DEFAULT_CAMERA = "corner"
STATE_ATOL = 1e-3  # 1 mm in Meta-World's positions: the float32 rounding of logged actions stays far below it


def replayable(sim: str) -> bool:
    return sim in ("metaworld", "lerobot")


def replay_frames(task: str, seed: int, states: np.ndarray, actions: np.ndarray, size: int, every: int,
                  camera: str = DEFAULT_CAMERA, on_step: Callable[[int], None] | None = None
                  ) -> tuple[dict[int, np.ndarray], str | None]:
    """({t: (size, size, 3) uint8} at t = 0, every, 2·every, ..., why the frames stop early or None) for the episode
    logged as ``states`` (T, 39) and ``actions`` (T, 4), replayed on ``task`` from env seed ``seed``. The frames end
    at the first step whose replayed state leaves the logged one."""
    from eqrl_offline.sim.cameras import CameraRig
    from eqrl_offline.sim.metaworld_env import make_metaworld, reset_seeded

    if size < 16 or every < 1:
        raise EqrlError("--camera-size", f"{size} px every {every} steps: expected a size >= 16 and every >= 1")
    env = make_metaworld(task)
    rig = None
    try:
        rig = CameraRig(env, (camera,), size, flag="--camera")
        return _walk(reset_seeded(env, seed), lambda a: np.asarray(env.step(a)[0], dtype=np.float64),
                     lambda: rig.render(camera), seed, states, actions, every, on_step)
    finally:
        if rig is not None:
            rig.close()
        env.close()


def replay_lerobot_frames(task: str, env_info: dict, seed: int, states: np.ndarray, actions: np.ndarray, every: int,
                          on_step: Callable[[int], None] | None = None) -> tuple[dict[int, np.ndarray], str | None]:
    """The same for an episode of LeRobot's env ``task`` (``sim/lerobot_env.py``): its own ``render()`` (PushT's top
    view, ALOHA's and Meta-World's cameras), at the env's render size; ``env_info`` is eval's record of the
    observation type and row layout the episode ran with."""
    from eqrl_offline.data.inputs import InputSpec
    from eqrl_offline.sim.lerobot_env import LeRobotSetup, LeRobotSimEnv

    if every < 1:
        raise EqrlError("--camera-size", f"every {every} steps: expected every >= 1")
    if not env_info.get("obs_type") or not env_info.get("obs_parts"):
        return {}, "no frames: the eval log does not record the LeRobot env's observation type (info.lerobot_env)"
    parts = [list(p) for p in env_info["obs_parts"]]
    env = None
    try:
        env = LeRobotSimEnv(LeRobotSetup(task, env_info["obs_type"], parts, InputSpec(), int(actions.shape[1])))
        inner = env.vec.envs[0]
        return _walk(env.reset(seed), lambda a: env.step(a)[0], lambda: np.ascontiguousarray(inner.render()), seed,
                     states, actions, every, on_step)
    except EqrlError:
        raise
    except Exception as e:  # noqa: BLE001 - the env packages raise many types when they cannot start
        return {}, f"no frames: lerobot:{task} could not be replayed ({type(e).__name__}: {str(e)[:100]})"
    finally:
        if env is not None:
            env.close()


def _walk(obs: np.ndarray, step: Callable, render: Callable, seed: int, states: np.ndarray, actions: np.ndarray,
          every: int, on_step: Callable[[int], None] | None) -> tuple[dict[int, np.ndarray], str | None]:
    """Step the logged actions from the reset observation ``obs``, rendering every ``every``-th step, until the
    replayed state leaves the logged one (then the frames stop and the reason is returned)."""
    frames: dict[int, np.ndarray] = {}
    for t in range(len(states)):
        gap = float(np.max(np.abs(obs[: states.shape[1]] - states[t])))
        if gap > STATE_ATOL:
            return frames, (f"frames stop at step {t} of {len(states)}: the replay of env seed {seed} leaves the "
                            f"logged states there (max |difference| {gap:.2g})")
        if t % every == 0:
            frames[t] = render()
        if on_step is not None:
            on_step(t)
        if t + 1 < len(states):
            obs = step(np.asarray(actions[t], dtype=np.float64))
    return frames, None
