"""LeRobot's own simulators in the elastic loop: ``--sim lerobot:<env_type>[/<task>]``.

The env is LeRobot's: its config from ``make_env_config``, built by ``make_env`` (a vector env of one) with the env
pre- and post-processors of ``make_env_pre_post_processors``; every observation goes through LeRobot's
``preprocess_observation`` (``pixels/<cam>`` -> ``observation.images.<cam>``, ``agent_pos`` -> ``observation.state``,
``environment_state`` -> ``observation.environment_state``) and the env pre-processor, as ``lerobot-eval``'s rollout
does (between queries of a lazy env only the state row is needed, and it is taken without the pipeline: the same
values). What differs is who picks the action: ``lerobot-eval`` calls ``select_action`` every step, the elastic loop asks
for a chunk with the (w, K, C) its scheduler picks. Success is read from the step's ``info`` as ``lerobot-eval`` reads
it (``final_info["is_success"]`` when the vector env reports an ended episode, else ``is_success``), and the episode
cap is the env's ``_max_episode_steps``.

The loop's observation row is the policy's: ``observation.state`` then ``observation.environment_state`` when the
policy takes one (``obs_parts``); frames come back to uint8 (B, 3, H, W) for :class:`~eqrl_offline.data.inputs.Inputs`
(LeRobot scales them by 1/255, so the round trip is exact). The observation type (``pixels_agent_pos``,
``environment_state_agent_pos``, ...) is the first of the env's that produces every input the policy takes.
"""

from __future__ import annotations

import importlib
import io
from contextlib import redirect_stdout
from dataclasses import dataclass, field

import numpy as np

from eqrl_offline.data.inputs import Inputs, InputSpec
from eqrl_offline.errors import EqrlError, first_line

STATE, ENV_STATE = "observation.state", "observation.environment_state"
RAW_KEYS = {STATE: "agent_pos", ENV_STATE: "environment_state"}  # what preprocess_observation renames
# the observation types of an env type, tried in order: the config's default first
OBS_TYPES = {"pusht": ("pixels_agent_pos", "environment_state_agent_pos"), "aloha": ("pixels_agent_pos", "pixels"),
             "metaworld": ("pixels_agent_pos", "pixels"), "libero": ("pixels_agent_pos", "pixels")}
# the module an env type imports, where it is not LeRobot's default gym_<type>
PACKAGES = {"libero": "libero", "libero_plus": "libero", "metaworld": "metaworld", "robocasa": "robocasa",
            "vlabench": "VLABench", "robotwin": "robotwin", "robomme": "robomme", "isaaclab_arena": "isaaclab"}
NOT_SIMULATORS = {"gym_manipulator": "a real robot's env (HIL-SERL), not a simulator"}
# the extra that installs an env type's package
EXTRAS = {"pusht": "pip install 'eqrl-offline[pusht]' (gym-pusht, pymunk)",
          "aloha": "pip install 'eqrl-offline[aloha]' (gym-aloha, dm-control)",
          "metaworld": "pip install metaworld", "libero": "pip install 'lerobot[libero]' (hf-libero)"}
FLAG = "--sim"


def parse_lerobot(task: str) -> tuple[str, str | None]:
    """``"aloha/AlohaTransferCube-v0"`` -> ("aloha", "AlohaTransferCube-v0"); ``"pusht"`` -> ("pusht", None): the
    config's own task."""
    env_type, _, name = task.partition("/")
    if not env_type:
        raise EqrlError(FLAG, f"lerobot:{task!r} is not lerobot:<env_type>[/<task>], e.g. lerobot:pusht/PushT-v0")
    return env_type, name or None


def known_env_types() -> list[str]:
    from lerobot.envs.configs import EnvConfig

    return sorted(EnvConfig.get_known_choices())


def env_config(task: str, obs_type: str | None = None):
    """LeRobot's config of ``<env_type>[/<task>]`` (its default task when none is named), refusing an env type it
    does not register."""
    from lerobot.envs.factory import make_env_config

    env_type, name = parse_lerobot(task)
    known = known_env_types()
    if env_type not in known:
        raise EqrlError(FLAG, f"lerobot env type {env_type!r} is not registered by LeRobot; it has {', '.join(known)}")
    kwargs = {k: v for k, v in (("task", name), ("obs_type", obs_type)) if v is not None}
    try:
        return make_env_config(env_type, **kwargs)
    except (ValueError, TypeError) as e:
        raise EqrlError(FLAG, f"lerobot:{task}: LeRobot refuses the config ({first_line(e, 140)})") from None


def check_env(cfg) -> None:
    """The env's package is installed and registers the task (gym id ``<package>/<task>``); libero's assets exist."""
    import gymnasium as gym

    if cfg.type in NOT_SIMULATORS:
        raise EqrlError(FLAG, f"lerobot:{cfg.type} is {NOT_SIMULATORS[cfg.type]}")
    package = PACKAGES.get(cfg.type, cfg.package_name)
    try:
        importlib.import_module(package)
    except ImportError as e:
        hint = EXTRAS.get(cfg.type, f"install the package {package}")
        raise EqrlError(FLAG, f"lerobot:{cfg.type} needs {package}, which is not installed ({first_line(e, 80)}); "
                              f"{hint}") from None
    if cfg.type == "libero":
        _check_libero_assets()
        return
    if cfg.type == "metaworld":
        from lerobot.envs.metaworld import TASK_DESCRIPTIONS

        if cfg.task not in TASK_DESCRIPTIONS and cfg.task.removeprefix("metaworld-") not in TASK_DESCRIPTIONS:
            raise EqrlError(FLAG, f"lerobot:metaworld has no task {cfg.task!r} (name one: lerobot:metaworld/<task>); "
                                  f"its tasks include {', '.join(sorted(TASK_DESCRIPTIONS)[:4])}, ...")
        return
    if cfg.gym_id not in gym.registry:
        ids = sorted(k.split("/", 1)[1] for k in gym.registry if k.startswith(f"{cfg.package_name}/"))
        raise EqrlError(FLAG, f"lerobot:{cfg.type} has no task {cfg.task!r}; {cfg.package_name} registers "
                              f"{', '.join(ids) or 'none'}")


def _check_libero_assets() -> None:
    """hf-libero downloads its scene meshes from the hub on first use; without them no LIBERO env can be built."""
    from pathlib import Path

    try:
        import libero.libero as lib

        root = Path(lib.get_libero_path("assets"))
    except Exception as e:  # noqa: BLE001 - its config lookup raises several types when nothing was set up
        raise EqrlError(FLAG, f"lerobot:libero: hf-libero's asset path cannot be read ({first_line(e, 100)})") from None
    if not root.is_dir() or not any(root.iterdir()):
        raise EqrlError(FLAG, f"lerobot:libero: hf-libero's scene assets are missing at {root} (they download from "
                              "the hub on first use, which this machine cannot reach)")


def check_spec(task: str) -> None:
    """``<env_type>[/<task>]`` names an env LeRobot registers, whose package is here: checked before any policy loads."""
    check_env(env_config(task))


def env_features(cfg) -> dict[str, tuple[int, ...]]:
    """The policy features the env produces (LeRobot's ``env_to_policy_features``): key -> shape, frames (C, H, W)."""
    from lerobot.envs.utils import env_to_policy_features

    return {k: tuple(int(s) for s in f.shape) for k, f in env_to_policy_features(cfg).items() if k != "action"}


def policy_needs(obs_parts: list, spec: InputSpec) -> dict[str, tuple[int, ...]]:
    return {**{k: (int(d),) for k, d in obs_parts}, **spec.images}


def _mismatch(needs: dict, have: dict, resize: bool) -> str | None:
    """What the env lacks of the policy's inputs, in words; None when it has them all."""
    for key, shape in needs.items():
        if key not in have:
            return f"the policy takes {key} {list(shape)}, which the env does not produce"
        got = have[key]
        if len(shape) == 3:
            same_aspect = got[0] == shape[0] and abs((got[1] / got[2]) / (shape[1] / shape[2]) - 1) <= 1 / 32
            if got != shape and not (resize and same_aspect):
                return f"the policy takes {key} {list(shape)}; the env renders it {list(got)}"
        elif got != shape:
            return f"the policy takes {key} {list(shape)}; the env's is {list(got)}"
    return None


@dataclass
class LeRobotSetup:
    """An env resolved for one policy: its config, the observation row's parts, the frames the policy takes."""

    task: str
    obs_type: str
    obs_parts: list = field(default_factory=list)
    spec: InputSpec = field(default_factory=InputSpec)
    action_dim: int = 0
    control_hz: float = 30.0

    @property
    def cfg(self):
        return env_config(self.task, self.obs_type)

    @property
    def obs_dim(self) -> int:
        return int(sum(d for _, d in self.obs_parts))


def resolve(task: str, obs_parts: list | None, spec: InputSpec, obs_dim: int, action_dim: int) -> LeRobotSetup:
    """The env config for a policy, every refusal before any env is built: an env type LeRobot does not register, a
    task the env does not have, a missing package, a policy input no observation type of the env produces."""
    cfg = env_config(task)
    check_env(cfg)
    feats = env_features(cfg)
    first = None
    for obs_type in dict.fromkeys((getattr(cfg, "obs_type", None), *OBS_TYPES.get(cfg.type, ()))):
        cand = cfg if obs_type in (None, getattr(cfg, "obs_type", None)) else env_config(task, obs_type)
        parts = [list(p) for p in obs_parts] if obs_parts else _default_parts(env_features(cand), obs_dim)
        why = _mismatch(policy_needs(parts, spec), env_features(cand), spec.resize)
        first = first or why
        if why is None:
            env_act = cand.features.get("action")
            if env_act is not None and int(env_act.shape[0]) != action_dim:
                raise EqrlError("--sampler", f"the policy's action has {action_dim} dims; lerobot:{task}'s has "
                                             f"{int(env_act.shape[0])}")
            return LeRobotSetup(task, obs_type, parts, spec, action_dim, float(cand.fps))
    produced = ", ".join(f"{k} {list(s)}" for k, s in feats.items())
    raise EqrlError("--sampler", f"{first} (lerobot:{task} produces {produced}, or the same under its other "
                                 "observation types)")


def _default_parts(feats: dict, obs_dim: int) -> list:
    """A sampler without ``obs_parts`` (a flow sampler): its row is the env's state, then its environment state."""
    parts = [[k, feats[k][0]] for k in (STATE, ENV_STATE) if k in feats]
    if sum(d for _, d in parts) != obs_dim and parts and parts[0][1] == obs_dim:
        parts = parts[:1]
    return parts or [[STATE, obs_dim]]


class LeRobotSimEnv:
    """One LeRobot env (a vector env of one, as ``make_env`` builds it) seen by the elastic loop: flat observation
    rows, a success flag in ``info``, and the policy's frames and task string from ``policy_inputs()``."""

    def __init__(self, setup: LeRobotSetup, task_text: str | None = None, lazy: bool = False):
        """``lazy``: render the policy's frames only at the steps :meth:`want_frames` asks for (``sim/lerobot_frames.py``;
        ALOHA and Meta-World), as the elastic loop does before each step."""
        from lerobot.envs.factory import make_env, make_env_pre_post_processors

        from eqrl_offline.sim.lerobot_frames import LAZY_TYPES, LazyFrames

        self.setup = setup
        cfg = setup.cfg
        with redirect_stdout(io.StringIO()):  # LeRobot prints the envs it builds
            envs = make_env(cfg, n_envs=1)
        self.vec = next(iter(next(iter(envs.values())).values()))
        self.pre, self.post = make_env_pre_post_processors(cfg, None)
        self.max_steps = int(self.vec.call("_max_episode_steps")[0])
        self.text = task_text
        self.processed: dict | None = None
        self.task_list: list[str] = [""]
        self.obs_dim, self.action_dim = setup.obs_dim, setup.action_dim
        self.frames = LazyFrames(self.vec.envs[0].unwrapped, cfg.type) if lazy and cfg.type in LAZY_TYPES else None
        self._identity = not self.pre.steps and not self.post.steps  # the env processors of every env but LIBERO
        self._fast = lazy and self._identity and all(k in RAW_KEYS for k, _ in setup.obs_parts)
        self._query_next = True

    def want_frames(self, needed: bool) -> None:
        """Whether the observation of the next step is handed to the policy (a query follows it); a policy that
        takes no frames never needs them."""
        self._query_next = needed
        if self.frames is not None:
            self.frames.needed = needed and bool(self.setup.spec.images)

    def _task(self) -> list[str]:
        if self.text is not None:
            return [self.text]
        for attr in ("task_description", "task"):
            try:
                return [str(t) for t in self.vec.call(attr)]
            except (AttributeError, NotImplementedError):
                continue
        return [""]

    def _row(self, raw: dict) -> np.ndarray:
        """LeRobot's observation pre-processing, then the policy's observation row [state, environment state].

        At a step no query reads (``want_frames(False)`` before it) and with identity env processors, the row is the
        raw arrays cast as ``preprocess_observation`` casts them (float32), the same values without the pipeline."""
        from lerobot.envs.utils import preprocess_observation

        if self._fast and not self._query_next:
            self.processed = None
            return np.concatenate([np.asarray(raw[RAW_KEYS[k]], np.float32).reshape(-1)
                                   for k, _ in self.setup.obs_parts]).astype(np.float64)
        obs = preprocess_observation(raw)
        obs["task"] = list(self.task_list)
        self.processed = self.pre(obs)
        return np.concatenate([self.processed[k][0].double().numpy() for k, _ in self.setup.obs_parts])

    def reset(self, seed: int) -> np.ndarray:
        from lerobot.envs.utils import NEW_ROLLOUT_OPTION

        self.want_frames(True)
        raw, _ = self.vec.reset(seed=[int(seed)], options={NEW_ROLLOUT_OPTION: True})
        self.task_list = self._task()  # an episode's task string, read once (lerobot-eval reads it every step)
        return self._row(raw)

    def step(self, action):
        import torch

        act = np.asarray(action, dtype=np.float32)[None]
        if not self._identity:
            act = self.post({"action": torch.as_tensor(act)})["action"].numpy()
        raw, reward, terminated, truncated, info = self.vec.step(act)
        success = _success(info)
        return self._row(raw), float(reward[0]), bool(terminated[0]), bool(truncated[0]), {"success": float(success)}

    def policy_inputs(self) -> Inputs:
        if self.processed is None or (self.frames is not None and not self.frames.fresh):
            raise RuntimeError("this step's frames were not rendered (want_frames(False) before it)")
        images = {k: frames_uint8(self.processed[k]) for k in self.setup.spec.images}
        return Inputs(images, list(self.processed.get("task", self.task_list)) if self.setup.spec.task else None)

    def close(self) -> None:
        self.vec.close()


def frames_uint8(frames) -> np.ndarray:
    """LeRobot's frames scaled to [0, 1] (a float tensor) back to uint8: exact, since they were uint8 / 255."""
    import torch

    return (frames * 255).round().clamp(0, 255).to(torch.uint8).numpy()


def _success(info: dict) -> bool:
    """``lerobot-eval``'s reading: the ended episode's ``final_info["is_success"]``, else the step's ``is_success``."""
    if "final_info" in info and isinstance(info["final_info"], dict) and "is_success" in info["final_info"]:
        return bool(np.asarray(info["final_info"]["is_success"]).reshape(-1)[0])
    if "is_success" in info:
        return bool(np.asarray(info["is_success"]).reshape(-1)[0])
    return False


def reset_lerobot(env: LeRobotSimEnv, seed: int) -> np.ndarray:
    return env.reset(seed)
