"""``eqrl score STORE --sampler DIR --out scores.parquet``."""

from __future__ import annotations

from pathlib import Path

import typer

from .common import handles_errors, out, progress


@handles_errors
def score_cmd(
    store: Path = typer.Argument(..., help="store written by 'eqrl ingest'"),
    sampler: Path = typer.Option(..., "--sampler", help="frozen sampler checkpoint"),
    out_path: Path = typer.Option(..., "--out", help="scores.parquet to write (with a .meta.json twin)"),
    k: str = typer.Option("1:15", "--k", help="K grid: range a:b[:step] or list"),
    c: str = typer.Option("5:40:5", "--c", help="C grid: range a:b[:step] or list"),
    seeds: int = typer.Option(4, "--seeds", help="latent draws per state"),
    stride: int = typer.Option(10, "--stride", help="score every stride-th frame"),
    latent: str = typer.Option("gaussian", "--latent", help="gaussian | zero | adaptor:DIR"),
    batch: int = typer.Option(256, "--batch", help="chunks per sampler call"),
    discrete: str = typer.Option("", "--discrete", help="discrete action dims scored separately, e.g. 3"),
    seed: int = typer.Option(0, "--seed"),
    engine: str = typer.Option("local", "--engine", help="local, or ray (Ray Data, one sampler per worker actor)"),
    address: str = typer.Option(None, "--address", help="ray: address of an existing cluster (default: a local Ray)"),
    workers: int = typer.Option(2, "--workers", help="ray: worker actors"),
    num_cpus: float = typer.Option(1.0, "--num-cpus", help="ray: CPUs per actor"),
    num_gpus: float = typer.Option(0.0, "--num-gpus", help="ray: GPUs per actor"),
    device: str = typer.Option("cpu", "--device"),
    report: bool = typer.Option(False, "--report", help="also write reports/scores-<dataset>.md"),
    report_dir: Path = typer.Option(Path("reports"), "--report-dir"),
    fidelity: Path = typer.Option(None, "--fidelity", help="base-schedule-<task>.json: also write proxy-fidelity-<task>.md/.json"),
) -> None:
    """Generate chunks at every (K, C) and score them against the expert's actions."""
    from eqrl_offline.data import Store
    from eqrl_offline.proxy.score import ScoreConfig, parse_grid, validate_inputs
    from eqrl_offline.proxy.score import score as run_score
    from eqrl_offline.sampler import load_sampler

    st = Store(store)
    smp = load_sampler(sampler, device=device)
    cfg = ScoreConfig(ks=parse_grid(k, "--k"), cs=parse_grid(c, "--c"), seeds=seeds, stride=stride, latent=latent,
                      batch=batch, discrete_dims=tuple(int(d) for d in discrete.split(",") if d), seed=seed)
    validate_inputs(st, smp, cfg)
    if engine == "ray":
        from eqrl_offline.scale.ray_engine import score_ray

        meta = score_ray(st, smp, out_path, cfg, str(store), str(sampler), address=address, workers=workers,
                         num_cpus_per_actor=num_cpus, num_gpus_per_actor=num_gpus, device=device)
    elif engine == "local":
        with progress() as bar:
            job = bar.add_task("score", total=None, info="")
            meta = run_score(st, smp, out_path, cfg, on_block=lambda d, n: bar.update(job, completed=d, total=n, info="states"))
    else:
        from eqrl_offline.errors import EqrlError

        raise EqrlError("--engine", f"{engine!r}; expected local or ray")
    out.print(f"{meta['rows']} rows, {meta['query_states']} states x {cfg.seeds} draws x {len(cfg.ks)} K, "
              f"{meta['chunks_per_s']:.0f} chunks/s -> {out_path}")
    if report:
        from eqrl_offline.report.scores_report import scores_report

        path = scores_report(out_path, st, report_dir, sampler=smp)
        out.print(f"report -> {path}")
    if fidelity is not None:
        from eqrl_offline.proxy.fidelity import write_fidelity_report

        doc = write_fidelity_report(out_path, fidelity, report_dir)
        ranked = ", ".join(f"{k} {v:+.2f}" for k, v in sorted(doc["variants"].items(), key=lambda kv: -kv[1]))
        out.print(f"proxy fidelity (Spearman vs closed-loop success): {ranked}; default {doc['default']}")
