"""``eqrl train-classifier STORE --scores SCORES --out DIR``: the ``classifier-steps`` peer (eqrl/step_classifier.py)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from .common import handles_errors, out
from .options import HELP, Force, Numerics, Seed, StoreArg, renamed


@handles_errors
def train_classifier_cmd(
    store: StoreArg,
    scores: Annotated[Path, typer.Option("--scores", help=HELP["--scores"])],
    out_dir: Annotated[Path, typer.Option("--out", help=HELP["--out"])],
    c0: Annotated[int, typer.Option("--c0", min=1, help="the chunk length the labels are read at, and executed")] = 20,
    delta: Annotated[float, typer.Option("--delta", help="label: the fewest K within this fraction of the state's "
                                         "best-to-worst proxy spread of its best K")] = 0.1,
    label_rule: Annotated[str | None, typer.Option("--label-rule", help="a state's proxy reward at each K: best (the "
                                                   "best latent draw, with drift; ranks cells like closed loop on the wall "
                                                   "testbed) or mean (over draws)  [default: best]")] = None,
    label_old: Annotated[str | None, typer.Option("--label", hidden=True)] = None,
    steps: Annotated[int, typer.Option("--steps", min=1, help=HELP["--steps"])] = 2000,
    hidden: Annotated[int, typer.Option("--hidden", min=1)] = 128,
    seed: Seed = 0,
    force: Force = False,
    numerics: Numerics = None,
) -> None:
    """Train a difficulty classifier that picks K per state from the offline proxy (DA-SIP-style) into the folder
    --out (safetensors + JSON); evaluate it with 'eqrl eval --method classifier-steps[:Q]=DIR'. --scores needs C0 and
    several K in its grid."""
    from eqrl_offline.eqrl.step_classifier import ClassifierConfig, train_from_files

    label = renamed("--label", "--label-rule", label_old, label_rule, "best")
    cfg = ClassifierConfig(c0=c0, delta=delta, steps=steps, hidden=hidden, seed=seed, label=label)
    doc = train_from_files(store, scores, out_dir, cfg, force=force)
    counts = ", ".join(f"K={k}: {n}" for k, n in doc["label_counts"].items())
    out.print(f"labels over {doc['states']} states ({counts}); held-out accuracy {doc['val_accuracy']:.2f} "
              f"(majority class {doc['val_accuracy_majority_class']:.2f}) -> {out_dir}")
