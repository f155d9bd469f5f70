"""``eqrl record --sim metaworld:<task>|aloha:<task> --episodes N --out DIR``."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from .common import handles_errors, out, progress
from .options import HELP, Cameras, Force, renamed


@handles_errors
def record_cmd(
    sim: Annotated[str, typer.Option("--sim", help=HELP["--sim"])],
    episodes: Annotated[int, typer.Option("--episodes", min=1, help=HELP["--episodes"])],
    out_dir: Annotated[Path, typer.Option("--out", help=HELP["--out"])],
    seed: Annotated[int, typer.Option("--seed", min=0, help=HELP["--seed"])] = 0,
    action_noise: Annotated[float, typer.Option("--action-noise", min=0.0, help="std of Gaussian noise on each executed action")] = 0.0,
    via_offset: Annotated[float, typer.Option("--via-offset", min=0.0, help="half-width of the per-episode random via-point detour")] = 0.0,
    camera: Cameras = [],  # noqa: B006
    cameras_old: Annotated[str, typer.Option("--cameras", hidden=True)] = None,
    image_size: Annotated[int, typer.Option("--image-size", min=8, help="square image size in pixels")] = 64,
    modes: Annotated[str, typer.Option("--modes", help="discrete expert strategies, one drawn per episode: wall-side (reach-wall, push-wall, pick-place-wall), peg-roll (aloha:insertion), handover-roll (aloha:transfer-cube)")] = None,
    state_dims: Annotated[int, typer.Option("--state-dims", min=1, help="split the observation: its first N dims are observation.state (Meta-World: 4, hand and gripper), the rest observation.environment_state")] = None,
    keep_failures: Annotated[bool, typer.Option("--keep-failures", help="keep episodes where the expert failed")] = False,
    max_steps: Annotated[int, typer.Option("--max-steps", min=1, help=HELP["--max-steps"])] = None,
    force: Force = False,
) -> None:
    """Record scripted Meta-World or ALOHA experts into a new LeRobot v3.0 dataset root --out (LeRobot's own writer),
    keeping --episodes successful episodes; episode i tries env seed SEED + attempt, and --seed also seeds the expert's
    noise and modes. Each --camera is recorded as the image feature observation.images.CAMERA. An aloha recording
    (transfer-cube, insertion) has the 14 joints as observation.state, the objects' poses as
    observation.environment_state and 14 joint targets as action, at 50 fps. --max-steps defaults to 500 on
    metaworld, 400 (gym-aloha's episode) on aloha, the env's own cap on a LeRobot env."""
    from eqrl_offline.sim.cameras import recorded_cameras
    from eqrl_offline.sim.metaworld_env import ExpertNoise
    from eqrl_offline.sim.record import RecordConfig, record, validate
    from eqrl_offline.sim.tasks import parse_sim

    kind, task = parse_sim(sim)
    listed = renamed("--cameras", "--camera", None if cameras_old is None else [c for c in cameras_old.split(",") if c],
                     camera or None, [])
    cams = recorded_cameras(listed)
    cfg = RecordConfig(task=task, episodes=episodes, out=out_dir, seed=seed, noise=ExpertNoise(action_noise, via_offset),
                       cameras=cams, image_size=image_size, keep_failures=keep_failures,
                       max_steps=max_steps or _default_max_steps(kind, task), strategy=modes, state_dims=state_dims,
                       force=force, sim=kind)
    validate(cfg)
    stats = {"ok": 0, "n": 0}
    with progress() as bar:
        job = bar.add_task("record", total=None, info="")

        def on_episode(attempts: int, success: bool) -> None:
            stats["n"] = attempts
            stats["ok"] += int(success)
            bar.update(job, completed=attempts, info=f"expert success {stats['ok']}/{attempts}")

        result = record(cfg, on_episode=on_episode)
    out.print(f"recorded {result.kept} episodes, {result.frames} frames -> {out_dir}")
    out.print(f"expert success rate: {result.success_rate:.1%} ({result.successes}/{result.attempts} attempts)")
    if result.modes:
        counts = {m: result.modes.count(m) for m in sorted(set(result.modes))}
        out.print("episode modes: " + ", ".join(f"{m} {n}" for m, n in counts.items()) + " (meta/eqrl_record.json)")


def _default_max_steps(kind: str, task: str) -> int:
    """An episode of the simulator: ALOHA's 400 steps, a LeRobot env's own cap, Meta-World's 500."""
    if kind == "lerobot":
        from eqrl_offline.sim.lerobot_record import episode_cap

        return episode_cap(task)
    return 400 if kind == "aloha" else 500
