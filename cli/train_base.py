"""``eqrl train-base STORE --out DIR``."""

from __future__ import annotations

from pathlib import Path

import typer

from eqrl_offline.data import Store
from eqrl_offline.sampler.train import TrainBaseConfig, train_base

from .common import handles_errors, out, progress


@handles_errors
def train_base_cmd(
    store: Path = typer.Argument(..., help="store written by 'eqrl ingest'"),
    out_dir: Path = typer.Option(..., "--out", help="checkpoint folder to write"),
    horizon: int = typer.Option(50, "--horizon", help="H, actions per chunk"),
    steps: int = typer.Option(20000, "--steps", help="gradient steps"),
    batch: int = typer.Option(256, "--batch"),
    lr: float = typer.Option(3e-4, "--lr"),
    hidden: int = typer.Option(512, "--hidden"),
    layers: int = typer.Option(4, "--layers"),
    latent: str = typer.Option("tiled", "--latent", help="tiled (w in R^A, DSRL-pi0) or full (w in R^{HxA})"),
    seed: int = typer.Option(0, "--seed"),
    device: str = typer.Option("cpu", "--device"),
    force: bool = typer.Option(False, "--force", help="replace an existing checkpoint"),
) -> None:
    """Train the built-in frozen flow-matching chunk sampler on a store."""
    st = Store(store)
    tc = TrainBaseConfig(horizon=horizon, latent=latent, steps=steps, batch=batch, lr=lr, hidden=hidden, layers=layers,
                         seed=seed, device=device)
    with progress() as bar:
        job = bar.add_task("train-base", total=steps, info="")

        def on_step(step: int, loss: float) -> None:
            if step % 25 == 0 or step == steps:
                bar.update(job, completed=step, info=f"loss {loss:.4f}")

        m = train_base(st, out_dir, tc, force=force, on_step=on_step)
    out.print(f"final loss {m['final_loss']:.4f} after {m['steps']} steps ({m['seconds']:.0f} s) -> {out_dir}")
