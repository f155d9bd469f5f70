"""``eqrl score STORE --sampler DIR --out scores.parquet``."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from .common import handles_errors, out, progress
from .options import (
    HELP,
    Address,
    DeviceOpt,
    Engine,
    EngineOpt,
    Force,
    Numerics,
    RawUnits,
    ReportDir,
    SamplerDir,
    Seed,
    StoreArg,
    TrustRemoteCode,
    existing,
    int_set,
    int_tuple,
    latent_choice,
)


@handles_errors
def score_cmd(
    store: StoreArg,
    sampler: SamplerDir,
    out_path: Annotated[Path, typer.Option("--out", help=HELP["--out"])],
    k: Annotated[str, typer.Option("--k", help="K grid: inclusive range a:b[:step] or list")] = "1:15",
    c: Annotated[str, typer.Option("--c", help="C grid: inclusive range a:b[:step] or list")] = "5:40:5",
    draws: Annotated[int, typer.Option("--draws", min=1, help=HELP["--draws"])] = 4,
    stride: Annotated[int, typer.Option("--stride", min=1, help=HELP["--stride"])] = 10,
    latent: Annotated[str, typer.Option("--latent", help="gaussian | zero | adaptor:DIR")] = "gaussian",
    batch: Annotated[int, typer.Option("--batch", min=1, help=HELP["--batch"])] = 256,
    discrete: Annotated[str, typer.Option("--discrete", help="discrete action dims scored separately, e.g. 3")] = "",
    seed: Seed = 0,
    engine: EngineOpt = Engine.local,
    address: Address = None,
    actors: Annotated[int, typer.Option("--actors", min=1, help="ray: worker actors")] = 2,
    num_cpus: Annotated[float, typer.Option("--num-cpus", min=0.0, help="ray: CPUs per actor")] = 1.0,
    num_gpus: Annotated[float, typer.Option("--num-gpus", min=0.0, help="ray: GPUs per actor")] = 0.0,
    device: DeviceOpt = "cpu",
    force: Force = False,
    raw_units: RawUnits = False,
    trust_remote_code: TrustRemoteCode = False,
    report_dir: ReportDir = None,
    fidelity: Annotated[Path | None, typer.Option("--fidelity", help=HELP["--fidelity"])] = None,
    peer_signals: Annotated[str | None, typer.Option("--peer-signals", metavar="K0,C0", help="also write the training-free "
                                                     "peers' signals at the scored states, at cell (K0, C0), to "
                                                     "SCORES.peers.parquet ('report schedule' reads them)")] = None,
    classifier: Annotated[Path | None, typer.Option("--classifier", help=HELP["--classifier"])] = None,
    numerics: Numerics = None,
) -> None:
    """Generate chunks at every (K, C) and score them against the expert's actions, into --out: scores.parquet with
    a .meta.json twin (with --engine ray, a folder). --classifier adds a step classifier's K to --peer-signals."""
    from eqrl_offline.data import Store
    from eqrl_offline.eqrl.policy import latent_policy
    from eqrl_offline.errors import EqrlError
    from eqrl_offline.fsutil import check_out
    from eqrl_offline.proxy.score import ScoreConfig, parse_grid, validate_inputs
    from eqrl_offline.proxy.score import score as run_score
    from eqrl_offline.sampler import load_sampler

    cfg = ScoreConfig(ks=parse_grid(k, "--k"), cs=parse_grid(c, "--c"), seeds=draws, stride=stride,
                      latent=latent_choice(latent), batch=batch,
                      discrete_dims=tuple(int_set(discrete, "--discrete", min_value=0, allow_empty=True)), seed=seed)
    if fidelity is not None and report_dir is None:
        raise EqrlError("--fidelity", "needs --report-dir DIR, where the proxy-fidelity report goes")
    if engine is Engine.local and address:
        raise EqrlError("--address", "is for --engine ray")
    cell = int_tuple(peer_signals, "--peer-signals", ("K0", "C0")) if peer_signals is not None else None
    if classifier is not None:
        if cell is None:
            raise EqrlError("--classifier", "needs --peer-signals K0,C0 (the classifier's K is one of the peers' signals)")
        existing(classifier, "--classifier", "classifier folder")
    if engine is Engine.local:
        check_out(out_path, force, kind="file")  # the ray engine resumes a matching folder, checked in score_ray
    if cell is not None:
        from eqrl_offline.analysis.peer_signals import signals_path

        check_out(signals_path(out_path), force, flag="--peer-signals", kind="file")
    st = Store(store)
    smp = load_sampler(sampler, device=device, raw_units=raw_units)
    validate_inputs(st, smp, cfg)
    if cell is not None and cell[1] > smp.horizon:
        raise EqrlError("--peer-signals", f"C0 = {cell[1]} exceeds the sampler's horizon H = {smp.horizon}")
    clf = None
    if classifier is not None:
        from eqrl_offline.eqrl.step_classifier import ClassifierSteps

        clf = ClassifierSteps(str(classifier), 0.5, sampler=smp)  # refuses a classifier of another sampler before the work
    policy = latent_policy(cfg.latent, smp)
    if engine is Engine.ray:
        from eqrl_offline.scale.ray_engine import score_ray

        meta = score_ray(st, smp, out_path, cfg, str(store), str(sampler), address=address, workers=actors,
                         num_cpus_per_actor=num_cpus, num_gpus_per_actor=num_gpus, device=device, force=force,
                         raw_units=raw_units)
    else:
        with progress() as bar:
            job = bar.add_task("score", total=None, info="")
            meta = run_score(st, smp, out_path, cfg, on_block=lambda d, n: bar.update(job, completed=d, total=n, info="states"),
                             policy=policy, force=force)
    out.print(f"{meta['rows']} rows, {meta['query_states']} states x {cfg.seeds} draws x {len(cfg.ks)} K, "
              + (f"{meta['chunks_per_s']:.0f} chunks/s" if meta.get("chunks_per_s") else "nothing left to score")
              + f" -> {out_path}")
    if cell is not None:
        from eqrl_offline.analysis.peer_signals import write_peer_signals
        from eqrl_offline.proxy.score import query_rows

        path = write_peer_signals(st, smp, out_path, query_rows(st, cfg.stride), *cell, classifier=clf, seed=seed,
                                  force=force)
        out.print(f"peer signals at (K, C) = {cell} -> {path}")
    if report_dir is not None:
        from eqrl_offline.analysis.scores import scores_report

        out.print(f"report -> {scores_report(out_path, st, report_dir, sampler=smp)}")
    if fidelity is not None:
        from eqrl_offline.analysis.fidelity import write_fidelity_report

        doc = write_fidelity_report(out_path, fidelity, report_dir)
        ranked = ", ".join(f"{k} {v:+.2f}" for k, v in sorted(doc["variants"].items(), key=lambda kv: -kv[1]))
        out.print(f"proxy fidelity (Spearman vs closed-loop success): {ranked}; headline {doc['headline']} (fixed in advance), in-sample best {doc['in_sample_best']}")
