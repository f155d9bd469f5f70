"""``eqrl train-online --sim metaworld:TASK --sampler DIR --preset X --out DIR``."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from .common import handles_errors, out
from .options import (
    HELP,
    Cameras,
    DeviceOpt,
    Force,
    Numerics,
    RawUnits,
    SamplerDir,
    TrustRemoteCode,
)


@handles_errors
def train_online_cmd(
    sim: Annotated[str, typer.Option("--sim", help=HELP["--sim"])],
    sampler: SamplerDir,
    out_dir: Annotated[Path, typer.Option("--out", help=HELP["--out"])],
    preset: Annotated[str, typer.Option("--preset", help=HELP["--preset"])] = "metaworld",
    config: Annotated[Path | None, typer.Option("--config", help=HELP["--config"])] = None,
    set_: Annotated[list[str], typer.Option("--set", help=HELP["--set"])] = [],  # noqa: B006
    init: Annotated[Path | None, typer.Option("--init", help="start from this offline adaptor (offline -> online)")] = None,
    offline_store: Annotated[Path | None, typer.Option("--offline-store", help="mix dataset-replay transitions of this "
                                                       "store into every batch (RLPD)")] = None,
    offline_ratio: Annotated[float, typer.Option("--offline-ratio", help="share of each batch from --offline-store")] = 0.5,
    offline_transitions: Annotated[int, typer.Option("--offline-transitions", help="dataset-replay transitions made "
                                                     "once with the starting policy (the offline half of the replay)")] = 4096,
    utd: Annotated[float, typer.Option("--utd", help="SAC updates per collected query")] = 1.0,
    env_steps: Annotated[int, typer.Option("--env-steps", help="environment steps to train for")] = 20_000,
    envs: Annotated[int, typer.Option("--envs", min=1, help=HELP["--envs"])] = 8,
    workers: Annotated[int, typer.Option("--workers", help=HELP["--workers"])] = 1,
    eval_every: Annotated[int, typer.Option("--eval-every", help="env steps between checkpoints (each evaluated)")] = 5_000,
    eval_episodes: Annotated[int, typer.Option("--eval-episodes", help="held-out episodes per checkpoint eval")] = 20,
    max_steps: Annotated[int, typer.Option("--max-steps", help=HELP["--max-steps"])] = 500,
    seed: Annotated[int | None, typer.Option("--seed", help=HELP["--seed"], min=0)] = None,
    resume: Annotated[bool, typer.Option("--resume", help=HELP["--resume"])] = False,
    force: Force = False,
    raw_units: RawUnits = False,
    trust_remote_code: TrustRemoteCode = False,
    camera: Cameras = [],  # noqa: B006
    numerics: Numerics = None,
    device: DeviceOpt = "cpu",
) -> None:
    """Train the adaptor in the simulator's closed loop, on the env's own success (from scratch or from an offline
    adaptor), with a deterministic eval on held-out seeds at every checkpoint, into the adaptor folder --out
    (+ checkpoints/ and curve.json). --envs: the envs of one collection wave, split over --workers (the processes the
    wave runs over, at most --envs); a run is deterministic for its number of workers."""
    import torch

    from eqrl_offline.eqrl.config import build_config
    from eqrl_offline.online.io import check_inputs, run_to_folder
    from eqrl_offline.online.loop import OnlineSpec
    from eqrl_offline.sim.cameras import parse_camera_map
    from eqrl_offline.sim.tasks import parse_sim

    kind, task = parse_sim(sim)
    check_inputs(kind, task, sampler, init, offline_store, offline_ratio)
    torch.set_num_threads(1)
    cfg = build_config(preset, config, list(set_) + ([f"seed={seed}"] if seed is not None else []))
    spec = OnlineSpec(task, str(sampler), cfg, env_steps=env_steps, envs=envs, workers=workers, utd=utd,
                      eval_every=eval_every,
                      eval_episodes=eval_episodes, init=str(init) if init else None,
                      offline_store=str(offline_store) if offline_store else None, offline_ratio=offline_ratio,
                      offline_transitions=offline_transitions,
                      max_steps=max_steps, raw_units=raw_units, cameras=parse_camera_map(camera), device=device,
                      sim=kind)

    def on_point(p: dict) -> None:
        out.print(f"env steps {p['env_steps']:>7}  grad steps {p['grad_steps']:>6}  success {p['success']:.2f}  "
                  f"rel NFE {p['rel_nfe']:.3f}  K {p['mean_K']:.1f}  C {p['mean_C']:.1f}")

    doc = run_to_folder(spec, out_dir, force=force, on_point=on_point, method=preset, resume=resume)
    out.print(f"final success {doc['final_success']:.2f}, success AUC {doc['auc']:.3f} over {doc['env_steps']} env steps "
              f"-> {out_dir}")
