"""``eqrl train-offline STORE --sampler DIR --preset metaworld --out DIR``."""

from __future__ import annotations

from pathlib import Path

import typer

from .common import handles_errors, out, progress


@handles_errors
def train_offline_cmd(
    store: Path = typer.Argument(..., help="store written by 'eqrl ingest'"),
    sampler: Path = typer.Option(..., "--sampler", help="frozen sampler checkpoint"),
    out_dir: Path = typer.Option(..., "--out", help="adaptor folder"),
    preset: str = typer.Option("metaworld", "--preset", help="metaworld | dsrl | steps-only | chunks-only | budget-only | matched-nfe-dsrl | paper-*"),
    config: Path = typer.Option(None, "--config", help="TOML file with EQRLConfig keys (optionally under [eqrl])"),
    set_: list[str] = typer.Option([], "--set", help="key=value override (repeatable)"),
    steps: int = typer.Option(None, "--steps", help="gradient steps (train_steps)"),
    seed: int = typer.Option(None, "--seed"),
    resume: bool = typer.Option(False, "--resume", help="continue a run in --out exactly where it stopped"),
    force: bool = typer.Option(False, "--force", help="replace an existing --out"),
    device: str = typer.Option("cpu", "--device"),
) -> None:
    """Train the EQRL adaptor (or DSRL / an ablation) on the dataset-replay MDP."""
    import shutil

    import torch

    from eqrl_offline.data import Store
    from eqrl_offline.eqrl.config import build_config
    from eqrl_offline.eqrl.trainer import OfflineTrainer
    from eqrl_offline.errors import EqrlError
    from eqrl_offline.sampler import load_sampler
    from eqrl_offline.sampler.flow import check_store_matches

    torch.set_num_threads(1)
    overrides = list(set_) + ([f"train_steps={steps}"] if steps is not None else []) + ([f"seed={seed}"] if seed is not None else [])
    cfg = build_config(preset, config, overrides)
    st = Store(store)
    smp = load_sampler(sampler, device=device)
    if hasattr(smp, "cfg"):
        check_store_matches(smp.cfg, st, sampler)
    if out_dir.exists() and not resume:
        if not force:
            raise EqrlError(out_dir, "already exists; pass --resume to continue it or --force to replace it")
        shutil.rmtree(out_dir)
    trainer = OfflineTrainer(cfg, st, smp, out_dir)
    if resume:
        trainer.resume()
    with progress() as bar:
        job = bar.add_task(f"train-offline [{cfg.preset}]", total=cfg.train_steps, completed=trainer.step, info="")

        def on_progress(m: dict) -> None:
            bar.update(job, completed=m["step"], info=(
                f"{m['steps_per_s']:.0f} st/s | Lq {m['critic_loss']:.3f} La {m['actor_loss']:.2f} a {m['alpha']:.3f} | "
                f"K {m['mean_K']:.1f} C {m['mean_C']:.1f} NFE {m['episode_nfe']:.3f} | q_std {m['q_std']:.3f}"))

        last = trainer.train(on_progress=on_progress)
    if last:
        out.print(f"step {last['step']}: mean K {last['mean_K']:.2f}, mean C {last['mean_C']:.2f}, episode NFE "
                  f"{last['episode_nfe']:.3f}, proxy success {last['proxy_success']:.2f} -> {out_dir}")
