"""``eqrl record --sim lerobot:<env>``: a scripted expert acting in LeRobot's own env, recorded as that env's features.

The dataset holds what LeRobot's pre-processing of the env's observation gives a policy (``observation.state``,
``observation.environment_state``, ``observation.image`` / ``observation.images.<cam>`` at the env's own resolution),
so a policy ``lerobot-train`` makes of it runs unchanged in ``lerobot-eval`` and in ``eqrl eval --sim lerobot:...``.

| env | observation type | expert (what it reads) |
|---|---|---|
| ``pusht`` | ``environment_state_agent_pos`` | ``sim/pusht_expert.py`` (the observation row itself) |
| ``aloha/AlohaTransferCube-v0``, ``aloha/AlohaInsertion-v0`` | ``pixels_agent_pos`` | ``sim/aloha_expert.py`` (joints and object poses from the physics) |
| ``metaworld/<task>`` | ``pixels_agent_pos`` | Meta-World's scripted policy (its 39-d state from the env) |
"""

from __future__ import annotations

import numpy as np

from eqrl_offline.data.inputs import InputSpec
from eqrl_offline.errors import EqrlError

ALOHA_TASKS = {"AlohaTransferCube-v0": "transfer-cube", "AlohaInsertion-v0": "insertion"}
OBS_TYPE = {"pusht": "environment_state_agent_pos", "aloha": "pixels_agent_pos", "metaworld": "pixels_agent_pos"}
PUSHT_TASK = "Push the T-shaped block onto the T-shaped target."


def episode_cap(task: str) -> int:
    """The env's own episode cap, without building it: its config's ``episode_length`` (PushT 300, ALOHA 400);
    LeRobot's Meta-World env runs 500 steps whatever its config says."""
    from eqrl_offline.sim.lerobot_env import env_config, parse_lerobot

    env_type, _ = parse_lerobot(task)
    if env_type == "metaworld":
        return 500
    return int(getattr(env_config(task, OBS_TYPE.get(env_type)), "episode_length", None) or 500)


def check(cfg) -> None:
    """Every option of a lerobot recording, before any env is built."""
    from eqrl_offline.sim.lerobot_env import check_env, env_config, parse_lerobot

    env_type, _ = parse_lerobot(cfg.task)
    if env_type not in OBS_TYPE:
        raise EqrlError("--sim", f"lerobot:{cfg.task}: record has scripted experts for lerobot:pusht, lerobot:aloha "
                                 "and lerobot:metaworld")
    from eqrl_offline.sim.metaworld_env import metaworld_only

    metaworld_only(cfg, "applies to eqrl's own Meta-World env; a lerobot recording holds the features LeRobot's "
                        "env gives a policy")
    if cfg.cameras:
        raise EqrlError("--camera", f"lerobot:{env_type} records the frames its env gives (none for pusht, which is "
                                    "recorded state-only), at the env's resolution")
    env_cfg = env_config(cfg.task, OBS_TYPE[env_type])
    check_env(env_cfg)
    if env_type == "aloha":
        from eqrl_offline.sim.aloha_expert import check_modes

        if env_cfg.task not in ALOHA_TASKS:
            raise EqrlError("--sim", f"lerobot:aloha/{env_cfg.task} has no scripted expert; expected "
                                     f"{' or '.join(ALOHA_TASKS)}")
        check_modes(ALOHA_TASKS[env_cfg.task], cfg.strategy)
    elif cfg.strategy is not None:
        raise EqrlError("--modes", f"lerobot:{env_type}'s expert has no modes")
    cap = episode_cap(cfg.task)
    if not 1 <= cfg.max_steps <= cap:
        raise EqrlError("--max-steps", f"{cfg.max_steps} is not in 1..{cap} (a {env_cfg.task} episode)")


class EnvFrames:
    """``record``'s camera rig for a LeRobot env: the frames its pre-processing gave for the current state, (H, W, 3)
    uint8 under their feature names."""

    def __init__(self, env, shapes: dict[str, tuple[int, int, int]]):
        self.env, self.shapes = env, shapes
        self.cameras = tuple(shapes)

    def frames(self) -> dict[str, np.ndarray]:
        from eqrl_offline.sim.lerobot_env import frames_uint8

        return {k: frames_uint8(self.env.processed[k][0].permute(1, 2, 0)) for k in self.cameras}

    def close(self) -> None:
        pass


class StateExpert:
    """A scripted expert that reads the simulator's own state (``state()``), not the policy's observation row."""

    def __init__(self, expert, state):
        self.expert, self.state = expert, state

    @property
    def mode(self):
        return self.expert.mode

    @property
    def wait(self):
        return self.expert.wait

    def start_episode(self) -> None:
        self.expert.start_episode()

    def act(self, obs: np.ndarray) -> np.ndarray:
        return np.asarray(self.expert.act(self.state()), dtype=np.float64)


def source(cfg):
    """(env, reset, expert, fps, robot type, frames rig or None, task string) of a lerobot recording."""
    from eqrl_offline.sim.lerobot_env import (
        ENV_STATE,
        STATE,
        LeRobotSetup,
        LeRobotSimEnv,
        env_config,
        env_features,
        parse_lerobot,
        reset_lerobot,
    )

    env_type, _ = parse_lerobot(cfg.task)
    env_cfg = env_config(cfg.task, OBS_TYPE[env_type])
    feats = env_features(env_cfg)
    parts = [[k, feats[k][0]] for k in (STATE, ENV_STATE) if k in feats]
    images = {k: s for k, s in feats.items() if len(s) == 3}
    setup = LeRobotSetup(cfg.task, OBS_TYPE[env_type], parts, InputSpec(images=images), feats_action(env_cfg),
                         float(env_cfg.fps))
    env = LeRobotSimEnv(setup, task_text="")
    try:
        return _with_expert(cfg, env, env_type, env_cfg, images, reset_lerobot)
    except BaseException:
        env.close()
        raise


def _with_expert(cfg, env, env_type: str, env_cfg, images: dict, reset_lerobot):
    rig = EnvFrames(env, {k: (s[1], s[2], s[0]) for k, s in images.items()}) if images else None
    rng = np.random.default_rng(cfg.seed)
    inner = env.vec.envs[0].unwrapped
    if env_type == "pusht":
        from eqrl_offline.sim.pusht_expert import PushTExpert

        return env, reset_lerobot, PushTExpert(), env_cfg.fps, "pusht", rig, PUSHT_TASK
    if env_type == "aloha":
        from eqrl_offline.sim.aloha_expert import AlohaExpert

        task = ALOHA_TASKS[env_cfg.task]

        def state():
            physics, t = inner._env.physics, inner._env.task
            return np.concatenate([t.get_qpos(physics), t.get_env_state(physics)])

        return (env, reset_lerobot, StateExpert(AlohaExpert(task, rng, cfg.strategy), state), env_cfg.fps, "aloha",
                rig, task.replace("-", " "))
    from metaworld.policies import ENV_POLICY_MAP

    name = env_cfg.task.removeprefix("metaworld-")
    policy = ENV_POLICY_MAP[name]()

    class _Policy:
        mode, wait = None, 0

        def start_episode(self):
            pass

        def act(self, obs):
            return np.clip(policy.get_action(obs), -1.0, 1.0)

    return (env, reset_lerobot, StateExpert(_Policy(), lambda: inner._env._get_obs()), env_cfg.fps, "sawyer", rig,
            inner.task_description)


def feats_action(env_cfg) -> int:
    return int(env_cfg.features["action"].shape[0])
