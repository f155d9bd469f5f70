"""``eqrl finetune --sim metaworld:TASK --sampler DIR --algorithm flow-noise|flow-sde --base K,C --out DIR``."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from .common import handles_errors, out
from .options import HELP, Force, Numerics, SamplerDir, existing, int_tuple, renamed


@handles_errors
def finetune_cmd(
    sim: Annotated[str, typer.Option("--sim", help=HELP["--sim"])],
    sampler: SamplerDir,
    out_dir: Annotated[Path, typer.Option("--out", help=HELP["--out"])],
    algorithm: Annotated[str | None, typer.Option("--algorithm", help="flow-noise (learned noise per denoising step, "
                                                  "ReinFlow) or flow-sde (the ODE's SDE with the same marginals, "
                                                  "Flow-GRPO)  [default: flow-sde]")] = None,
    method_old: Annotated[str | None, typer.Option("--method", hidden=True)] = None,
    base: Annotated[str, typer.Option("--base", help=HELP["--base"])] = "10,20",
    noise_level: Annotated[float, typer.Option("--noise-level", help="flow-sde: a in sigma_t = a*sqrt(t/(1-t))")] = 0.1,
    set_: Annotated[list[str], typer.Option("--set", help=HELP["--set"])] = [],  # noqa: B006
    env_steps: Annotated[int, typer.Option("--env-steps", help="environment steps to train for")] = 20_000,
    eval_every: Annotated[int, typer.Option("--eval-every", help="env steps between checkpoints (each evaluated)")] = 5_000,
    eval_episodes: Annotated[int, typer.Option("--eval-episodes", help="held-out episodes per checkpoint eval")] = 20,
    max_steps: Annotated[int, typer.Option("--max-steps", help=HELP["--max-steps"])] = 500,
    seed: Annotated[int, typer.Option("--seed", min=0, help=HELP["--seed"])] = 0,
    resume: Annotated[bool, typer.Option("--resume", help=HELP["--resume"])] = False,
    force: Force = False,
    numerics: Numerics = None,
) -> None:
    """Fine-tune the built-in flow sampler's own weights online with PPO (the paper's NOISE and SDE baselines), with a
    deterministic eval of the ODE sampler on held-out seeds at every checkpoint. --out is the fine-tuned sampler folder
    (+ checkpoints/ and curve.json); --base is the fixed cell the policy runs and is fine-tuned at (default 10,20)."""
    import torch

    from eqrl_offline.errors import EqrlError
    from eqrl_offline.finetune.io import run_to_folder
    from eqrl_offline.finetune.loop import (
        FinetuneSpec,
        build_finetune_config,
        built_in_horizon,
        check_config,
    )
    from eqrl_offline.sim.tasks import parse_sim

    method = renamed("--method", "--algorithm", method_old, algorithm, "flow-sde")
    kind, task = parse_sim(sim)
    if kind != "metaworld":
        raise EqrlError("--sim", f"{sim!r}: fine-tuning runs on Meta-World")
    existing(sampler, "--sampler", "sampler folder")
    horizon = built_in_horizon(sampler)
    from eqrl_offline.sampler.train import sampler_task

    trained_on = sampler_task(sampler)
    if trained_on is not None and parse_sim(f"metaworld:{trained_on}")[1] != task:
        raise EqrlError("--sim", f"{sim!r}: the sampler {sampler} was trained on {trained_on} (its metrics.json); "
                                 "fine-tuning needs the task its sampler was trained for")
    cfg = build_finetune_config(method, int_tuple(base, "--base", ("K", "C")), list(set_), seed, noise_level)
    check_config(cfg, horizon)
    torch.set_num_threads(1)
    spec = FinetuneSpec(task, str(sampler), cfg, env_steps=env_steps, eval_every=eval_every,
                        eval_episodes=eval_episodes, max_steps=max_steps)

    def on_point(p: dict) -> None:
        out.print(f"env steps {p['env_steps']:>7}  updates {p['updates']:>5}  success {p['success']:.2f}  "
                  f"rel NFE {p['rel_nfe']:.3f}")

    doc = run_to_folder(spec, out_dir, force=force, on_point=on_point, resume=resume)
    out.print(f"final success {doc['final_success']:.2f}, success AUC {doc['auc']:.3f} over {doc['env_steps']} env steps "
              f"-> {out_dir}")
