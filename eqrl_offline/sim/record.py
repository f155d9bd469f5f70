"""``eqrl record``: scripted Meta-World or ALOHA experts -> a LeRobot v3.0 dataset, through LeRobot's own writer."""

from __future__ import annotations

import shutil
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from eqrl_offline.errors import EqrlError
from eqrl_offline.fsutil import check_out, clean_stale, publish, tmp_sibling, write_json_atomic
from eqrl_offline.sim.cameras import CameraRig
from eqrl_offline.sim.metaworld_env import (
    CONTROL_HZ,
    ExpertNoise,
    NoisyExpert,
    make_metaworld,
    metaworld_only,
    reset_seeded,
)
from eqrl_offline.sim.tasks import task_text


@dataclass
class RecordConfig:
    task: str
    episodes: int
    out: Path
    seed: int = 0
    noise: ExpertNoise = field(default_factory=ExpertNoise)
    cameras: tuple[str, ...] = ()
    image_size: int = 64
    keep_failures: bool = False
    max_steps: int = 500
    post_success_steps: int = 5
    max_attempts_factor: int = 4
    state_dims: int | None = None  # split: the first N dims -> observation.state, the rest -> observation.environment_state
    strategy: str | None = None  # discrete expert modes (sim/strategies.py); the mode of every episode is recorded
    force: bool = False  # replace an existing --out (published by one rename once the new dataset is whole)
    sim: str = "metaworld"  # or "aloha" (sim/aloha_expert.py): state = the 14 joints, environment_state = the objects;
    # or "lerobot" (LeRobot's own env, sim/lerobot_record.py): the features its env gives a policy


@dataclass
class RecordResult:
    attempts: int
    successes: int
    kept: int
    frames: int
    seeds: list[int]
    modes: list[str] = field(default_factory=list)
    waits: list[int] = field(default_factory=list)

    @property
    def success_rate(self) -> float:
        return self.successes / max(self.attempts, 1)


def dataset_features(state_dim: int, action_dim: int, cameras: tuple[str, ...], size: int,
                     state_dims: int | None = None, images: dict | None = None) -> dict:
    """LeRobot features; with ``state_dims`` the observation is split into the agent's own state (its first
    ``state_dims`` entries) and ``observation.environment_state`` (the rest), in that order, so that the two
    concatenated are the simulator's observation again. ``images``: frame features of other names and sizes,
    key -> (H, W, 3) (a LeRobot env's own)."""
    own = state_dim if state_dims is None else state_dims
    feats = {
        "observation.state": {"dtype": "float32", "shape": (own,), "names": None},
        "action": {"dtype": "float32", "shape": (action_dim,), "names": None},
        "next.reward": {"dtype": "float32", "shape": (1,), "names": None},
        "next.success": {"dtype": "bool", "shape": (1,), "names": None},
        "next.done": {"dtype": "bool", "shape": (1,), "names": None},
    }
    if state_dims is not None:
        feats["observation.environment_state"] = {"dtype": "float32", "shape": (state_dim - state_dims,), "names": None}
    for cam in cameras:
        feats[f"observation.images.{cam}"] = {"dtype": "image", "shape": (size, size, 3), "names": ["height", "width", "channels"]}
    for key, shape in (images or {}).items():
        feats[key] = {"dtype": "image", "shape": tuple(shape), "names": ["height", "width", "channels"]}
    return feats


def rollout_expert(env, expert: NoisyExpert, seed: int, cfg: RecordConfig, rig: CameraRig | None,
                   reset: Callable = reset_seeded) -> tuple[list[dict], bool]:
    """One expert episode; each frame holds the state before the action, the action, and what followed it."""
    obs = reset(env, seed)
    expert.start_episode()
    frames: list[dict] = []
    success_at = None
    for t in range(cfg.max_steps):
        images = rig.frames() if rig is not None and rig.cameras else {}
        action = expert.act(obs)
        next_obs, reward, terminated, truncated, info = env.step(action)
        success = bool(info.get("success", 0.0) > 0.5)
        if success and success_at is None:
            success_at = t
        stop = terminated or truncated or t == cfg.max_steps - 1
        stop = stop or (success_at is not None and t >= success_at + cfg.post_success_steps)
        split = cfg.state_dims if cfg.state_dims is not None else len(obs)
        env_state = {"observation.environment_state": obs[split:].astype(np.float32)} if cfg.state_dims is not None else {}
        frames.append({
            "observation.state": obs[:split].astype(np.float32),
            **env_state,
            "action": action.astype(np.float32),
            "next.reward": np.array([reward], dtype=np.float32),
            "next.success": np.array([success], dtype=bool),
            "next.done": np.array([stop], dtype=bool),
            **images,
        })
        obs = np.asarray(next_obs, dtype=np.float64)
        if stop:
            break
    return frames, success_at is not None


def validate(cfg: RecordConfig) -> None:
    """Every option checked before any work (the CLI calls this before it shows progress)."""
    from eqrl_offline.sim.metaworld_env import OBS_DIM

    if cfg.episodes < 1:
        raise EqrlError("--episodes", f"{cfg.episodes} episodes requested; expected at least 1")
    if cfg.sim == "aloha":
        return validate_aloha(cfg)
    if cfg.sim == "lerobot":
        from eqrl_offline.sim.lerobot_record import check

        return check(cfg)
    if cfg.state_dims is not None and not 1 <= cfg.state_dims < OBS_DIM:
        raise EqrlError("--state-dims", f"{cfg.state_dims} is not in 1..{OBS_DIM - 1} (the observation has {OBS_DIM} dims)")
    if cfg.strategy is not None:
        from eqrl_offline.sim.strategies import check_strategy

        check_strategy(cfg.strategy, cfg.task)


def validate_aloha(cfg: RecordConfig) -> None:
    from eqrl_offline.sim.aloha_env import ALOHA_MAX_STEPS, check_aloha, check_task
    from eqrl_offline.sim.aloha_expert import check_modes

    check_task(cfg.task)
    check_modes(cfg.task, cfg.strategy)
    metaworld_only(cfg, "applies to Meta-World only; an aloha recording's state is its 14 joints and its "
                        "environment_state the objects' poses")
    if not 1 <= cfg.max_steps <= ALOHA_MAX_STEPS:
        raise EqrlError("--max-steps", f"{cfg.max_steps} is not in 1..{ALOHA_MAX_STEPS} (an ALOHA episode)")
    check_aloha()


def _source(cfg: RecordConfig):
    """(env, reset(env, seed), expert, fps, robot type) of the simulator ``cfg.sim``."""
    rng = np.random.default_rng(cfg.seed)
    if cfg.sim == "aloha":
        from eqrl_offline.sim.aloha_env import ALOHA_HZ, make_aloha, reset_aloha
        from eqrl_offline.sim.aloha_expert import AlohaExpert

        expert = AlohaExpert(cfg.task, rng, cfg.strategy)
        return make_aloha(cfg.task), reset_aloha, expert, ALOHA_HZ, "aloha"
    env = make_metaworld(cfg.task)  # first: it refuses a task without a scripted expert in one line
    try:
        return env, reset_seeded, NoisyExpert(cfg.task, cfg.noise, rng, cfg.strategy), CONTROL_HZ, "sawyer"
    except BaseException:
        env.close()
        raise


def record(cfg: RecordConfig, on_episode: Callable[[int, bool], None] | None = None) -> RecordResult:
    """Record ``cfg.episodes`` kept episodes (failures dropped unless ``keep_failures``) into ``cfg.out``.

    Written to a temporary sibling and renamed, so an interrupted run leaves nothing at ``cfg.out``.
    """
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    out = Path(cfg.out)
    validate(cfg)
    check_out(out, force=cfg.force, kind="dir")
    if cfg.sim == "aloha":  # the joints are the state, the rest of the observation the objects' poses
        cfg = replace(cfg, state_dims=14)
    if cfg.sim != "metaworld":  # the env ends an episode at success
        cfg = replace(cfg, post_success_steps=0)
    rig, tmp, images, text = None, None, {}, None
    if cfg.sim == "lerobot":
        from eqrl_offline.sim.lerobot_record import source

        env, reset, expert, fps, robot, rig, text = source(cfg)
        parts = env.setup.obs_parts
        cfg = replace(cfg, state_dims=parts[0][1] if len(parts) > 1 else None)
        images = rig.shapes if rig is not None else {}
    else:
        env, reset, expert, fps, robot = _source(cfg)
    try:
        if cfg.cameras:
            rig = CameraRig(env, cfg.cameras, cfg.image_size)
        state_dim = env.obs_dim if cfg.sim != "metaworld" else env.observation_space.shape[0]
        action_dim = env.action_dim if cfg.sim != "metaworld" else env.action_space.shape[0]
        out.parent.mkdir(parents=True, exist_ok=True)
        clean_stale(out)
        tmp = tmp_sibling(out)
        shutil.rmtree(tmp, ignore_errors=True)
        ds = LeRobotDataset.create(
            repo_id=f"eqrl/{cfg.task}",
            fps=int(fps),
            features=dataset_features(state_dim, action_dim, cfg.cameras, cfg.image_size, cfg.state_dims, images),
            root=tmp,
            robot_type=robot,
            use_videos=False,
        )
        text = text or (task_text(cfg.task) if cfg.sim == "metaworld" else cfg.task.replace("-", " "))
        result = RecordResult(attempts=0, successes=0, kept=0, frames=0, seeds=[])
        while result.kept < cfg.episodes:
            if result.attempts >= cfg.max_attempts_factor * cfg.episodes:
                raise EqrlError("--episodes", f"only {result.kept} of {cfg.episodes} expert episodes succeeded in {result.attempts} attempts; lower the noise or pass --keep-failures")
            seed = cfg.seed + result.attempts
            frames, success = rollout_expert(env, expert, seed, cfg, rig, reset)
            result.attempts += 1
            result.successes += int(success)
            if success or cfg.keep_failures:
                for f in frames:
                    ds.add_frame({**f, "task": text})
                ds.save_episode()
                result.kept += 1
                result.frames += len(frames)
                result.seeds.append(seed)
                if expert.mode is not None:
                    result.modes.append(expert.mode)
                    result.waits.append(expert.wait)
            if on_episode is not None:
                on_episode(result.attempts, success)
        ds.finalize()
        write_json_atomic(tmp / "meta" / "eqrl_record.json", {
            "sim": cfg.sim, "task": cfg.task, "seed": cfg.seed, "episode_seeds": result.seeds, "attempts": result.attempts,
            "expert_successes": result.successes, "noise": asdict(cfg.noise), "cameras": list(cfg.cameras),
            "image_size": cfg.image_size, "keep_failures": cfg.keep_failures, "max_steps": cfg.max_steps,
            "post_success_steps": cfg.post_success_steps, "state_dims": cfg.state_dims,
            **({"strategy": cfg.strategy, "episode_modes": result.modes, "episode_waits": result.waits}
               if cfg.strategy is not None else {}),
        })
        publish(tmp, out, replace=cfg.force)
    except BaseException:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
        raise
    finally:
        if rig is not None:
            rig.close()
        env.close()
    return result
