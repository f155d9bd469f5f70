"""``eqrl train-base STORE --out DIR``."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from .common import handles_errors, out, progress
from .options import HELP, DeviceOpt, Force, Numerics, Seed, StoreArg, TrainLatent, renamed


@handles_errors
def train_base_cmd(
    store: StoreArg,
    out_dir: Annotated[Path, typer.Option("--out", help=HELP["--out"])],
    horizon: Annotated[int, typer.Option("--horizon", min=1, help="H, actions per chunk")] = 50,
    steps: Annotated[int, typer.Option("--steps", min=1, help=HELP["--steps"])] = 20000,
    batch: Annotated[int, typer.Option("--batch", help=HELP["--batch"], min=1)] = 256,
    lr: Annotated[float, typer.Option("--lr", min=0.0, help="learning rate (> 0)")] = 3e-4,
    hidden: Annotated[int, typer.Option("--hidden", min=1)] = 512,
    layers: Annotated[int, typer.Option("--layers", min=1)] = 4,
    latent_shape: Annotated[TrainLatent | None, typer.Option("--latent-shape", help="tiled (w in R^A, DSRL-pi0) or full "
                                                             "(w in R^{HxA})  [default: tiled]")] = None,
    latent_old: Annotated[TrainLatent | None, typer.Option("--latent", hidden=True)] = None,
    predict: Annotated[str, typer.Option("--predict", help="what the network outputs: velocity (v_θ) or data (the chunk, "
                                         "v_θ = (x_τ − Â)/τ; for chunks wider than --hidden, e.g. ALOHA's 50 × 14)")] = "velocity",
    seed: Seed = 0,
    device: DeviceOpt = "cpu",
    force: Force = False,
    numerics: Numerics = None,
) -> None:
    """Train the built-in frozen flow-matching chunk sampler on a store; --out is the checkpoint folder it writes."""
    from eqrl_offline.data import Store
    from eqrl_offline.sampler.train import TrainBaseConfig, train_base

    latent = renamed("--latent", "--latent-shape", latent_old, latent_shape, TrainLatent.tiled)
    st = Store(store)
    tc = TrainBaseConfig(horizon=horizon, latent=latent.value, steps=steps, batch=batch, lr=lr, hidden=hidden, layers=layers,
                         seed=seed, device=device, predict=predict)
    with progress() as bar:
        job = bar.add_task("train-base", total=steps, info="")

        def on_step(step: int, loss: float) -> None:
            if step % 25 == 0 or step == steps:
                bar.update(job, completed=step, info=f"loss {loss:.4f}")

        m = train_base(st, out_dir, tc, force=force, on_step=on_step)
    out.print(f"final loss {m['final_loss']:.4f} after {m['steps']} steps ({m['seconds']:.0f} s) -> {out_dir}")
