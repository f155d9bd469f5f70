"""``eqrl recommend STORE --sampler DIR [--max-nfe X] [--latency-profile P --max-ms M] [--json]``."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer

from .common import handles_errors, out
from .options import (
    HELP,
    DeviceOpt,
    Numerics,
    RawUnits,
    SamplerDir,
    Seed,
    StoreArg,
    TrustRemoteCode,
    positive,
)

GRID_K, GRID_C = (1, 2, 3, 5, 10, 15), (5, 10, 20, 40)



@handles_errors
def recommend_cmd(
    store: StoreArg,
    sampler: SamplerDir,
    scores: Annotated[Path | None, typer.Option("--scores", help=HELP["--scores"])] = None,
    max_nfe: Annotated[float | None, typer.Option("--max-nfe", callback=positive, help="budget: K/C at most this")] = None,
    latency_profile: Annotated[str, typer.Option("--latency-profile", help=HELP["--latency-profile"])] = "measured",
    max_ms: Annotated[float | None, typer.Option("--max-ms", callback=positive, help="budget: inference ms per "
                                                 "executed action, (prefix + K step) / C, under --latency-profile")] = None,
    draws: Annotated[int, typer.Option("--draws", min=1, help=HELP["--draws"])] = 4,
    stride: Annotated[int, typer.Option("--stride", min=1, help=HELP["--stride"])] = 20,
    seed: Seed = 0,
    device: DeviceOpt = "cpu",
    raw_units: RawUnits = False,
    trust_remote_code: TrustRemoteCode = False,
    as_json: Annotated[bool, typer.Option("--json", help=HELP["--json"])] = False,
    numerics: Numerics = None,
) -> None:
    """The fixed (K, C) the offline proxy ranks best under the budget: a training-free schedule. Without --scores
    the store is scored here (K 1,2,3,5,10,15 x C 5,10,20,40, with --draws and --stride); --json prints the
    recommendation."""
    from eqrl_offline.analysis.recommend import recommend_for_store
    from eqrl_offline.latency import parse_latency_profile

    profile = parse_latency_profile(latency_profile)
    doc = recommend_for_store(store, sampler, scores, max_nfe=max_nfe, profile=profile, max_ms=max_ms,
                              draws=draws, stride=stride, seed=seed, device=device, raw_units=raw_units,
                              grid=(GRID_K, GRID_C))
    if as_json:
        typer.echo(json.dumps(doc, indent=2))
        return
    r = doc["recommended"]
    unit = doc["budget"]["latency_profile"]
    out.print(f"recommended: K = {r['K']} denoising steps, C = {r['C']} executed actions (n_action_steps) — "
              f"Rel. NFE {r['rel_nfe']:.3f}, {r['ms_per_action']:.2f} ms of inference per action ({unit})")
    for c in doc["runners_up"]:
        out.print(f"  runner-up: K = {c['K']:>2}, C = {c['C']:>2}  proxy {c['score']:.4f}  Rel. NFE {c['rel_nfe']:.3f}  "
                  f"{c['ms_per_action']:.2f} ms/action")
    margin = f"{100 * doc['margin']:.1f} %" if doc["margin"] is not None else "n/a (one feasible cell)"
    out.print(f"proxy {doc['variant']} {r['score']:.4f}; margin to the runner-up {margin}; the pick stays best of all "
              f"{doc['feasible_cells']} feasible cells in {100 * doc['stability']:.0f} % of bootstrap resamples of the "
              f"{doc['query_states']} scored states")
    fid = ", ".join(f"{t} {v:+.2f}" for t, v in doc["fidelity_on_shipped_tasks"].items())
    out.print(f"how far to trust it: on the shipped tasks this proxy ranks the fixed cells like closed-loop success at "
              f"Spearman {fid} (reports/proxy-fidelity-*.md); check the pick with 'eqrl eval --method fixed:K,C'")
