"""``eqrl eval --sim metaworld:<task> --sampler DIR --out DIR``."""

from __future__ import annotations

import os
import sys
from pathlib import Path
from typing import Annotated

import typer

from .common import handles_errors, out, progress
from .options import (
    HELP,
    Address,
    Cameras,
    DeviceOpt,
    Engine,
    EngineOpt,
    Episodes,
    Force,
    Numerics,
    RawUnits,
    ReportDir,
    SamplerDir,
    TaskText,
    TrustRemoteCode,
    Workers,
    file_label,
    int_set,
)


@handles_errors
def eval_cmd(
    sim: Annotated[str, typer.Option("--sim", help=HELP["--sim"])],
    sampler: SamplerDir,
    out_dir: Annotated[Path, typer.Option("--out", help=HELP["--out"])],
    method: Annotated[list[str], typer.Option("--method", help=HELP["--method"])] = [],  # noqa: B006
    fixed_grid: Annotated[bool, typer.Option("--fixed-grid", help="evaluate the whole fixed-schedule table")] = False,
    grid_k: Annotated[str, typer.Option("--grid-k", help="--fixed-grid: the K values of the table (list or inclusive a:b range)")] = "1,2,3,5,10,15",
    grid_c: Annotated[str, typer.Option("--grid-c", help="--fixed-grid: the C values of the table")] = "5,10,20,40",
    grid_cross: Annotated[str, typer.Option("--grid-cross", help="--fixed-grid: only the row C = C0 and column K = K0, given as K0,C0")] = None,
    episodes: Episodes = 50,
    seeds: Annotated[str, typer.Option("--seeds", help="eval seed indices, e.g. 0 or 0,1,2 (held out from training)")] = "0",
    workers: Workers = 1,
    batch_envs: Annotated[int, typer.Option("--batch-envs", min=1, help="envs stepped together per worker (sampler batch)")] = 25,
    device: DeviceOpt = "cpu",
    max_steps: Annotated[int, typer.Option("--max-steps", help=HELP["--max-steps"], min=1)] = 500,
    reference: Annotated[str, typer.Option("--reference", help="method the differences are taken against")] = "dsrl",
    report_dir: ReportDir = None,
    label: Annotated[str, typer.Option("--label", help="--fixed-grid: names the table base-schedule-<task>-<label> (one per sampler)")] = None,
    no_steps: Annotated[bool, typer.Option("--no-steps", help="do not write steps.parquet rows")] = False,
    engine: EngineOpt = Engine.local,
    address: Address = None,
    allow_partial: Annotated[bool, typer.Option("--allow-partial", help="evaluate adaptors whose training did not finish")] = False,
    force: Force = False,
    raw_units: RawUnits = False,
    trust_remote_code: TrustRemoteCode = False,
    camera: Cameras = [],  # noqa: B006
    task_text: TaskText = None,
    latency_profile: Annotated[str, typer.Option("--latency-profile", help=HELP["--latency-profile"])] = "measured",
    numerics: Numerics = None,
) -> None:
    """Closed-loop MuJoCo evaluation: success, amortized NFE and time side by side, into the folder --out
    (summary.json, queries/steps parquet) and, with --report-dir, its reports."""
    from eqrl_offline.analysis.eval import seeds_note, write_eval_reports
    from eqrl_offline.errors import EqrlError
    from eqrl_offline.fsutil import check_out
    from eqrl_offline.latency import LatencyProfile, parse_latency_profile, profiles_for
    from eqrl_offline.proxy.score import parse_grid
    from eqrl_offline.scale.ray_engine import eval_ray
    from eqrl_offline.sim.cameras import parse_camera_map
    from eqrl_offline.sim.eval_io import write_eval_log
    from eqrl_offline.sim.evaluate import EvalSpec, episode_list, evaluate_local
    from eqrl_offline.sim.methods import fixed_grid_methods, parse_method
    from eqrl_offline.sim.summary import summarize_methods
    from eqrl_offline.sim.tasks import parse_sim

    kind, task = parse_sim(sim)
    file_label(label, "--label")
    chosen = parse_latency_profile(latency_profile)
    cross = None
    if grid_cross is not None:
        parts = grid_cross.split(",")
        if len(parts) != 2 or not all(p.strip().isdigit() and int(p) > 0 for p in parts) or not fixed_grid:
            raise EqrlError("--grid-cross", f"{grid_cross!r}: expected K0,C0 (two positive integers) together with --fixed-grid")
        cross = (int(parts[0]), int(parts[1]))
    grid = fixed_grid_methods(parse_grid(grid_k, "--grid-k"), parse_grid(grid_c, "--grid-c"), cross) if fixed_grid else []
    seed_list = int_set(seeds, "--seeds", min_value=0)
    cameras = parse_camera_map(camera)
    check_out(out_dir, force, kind="dir")
    spec = EvalSpec(task, str(sampler), [parse_method(m) for m in method] + grid, episode_list(episodes, seed_list), sim=kind,
                    workers=workers, batch_envs=batch_envs, max_steps=max_steps, device=device, log_steps=not no_steps,
                    allow_partial=allow_partial, raw_units=raw_units, cameras=cameras, task_text=task_text)
    engines = {Engine.local: evaluate_local, Engine.ray: eval_ray}
    with progress() as bar:
        job = bar.add_task("eval", total=len(spec.episodes) * len(spec.methods), info="")
        done = {"n": 0, "ok": 0}
        lines = os.environ.get("EQRL_PROGRESS_LINES") == "1"

        def on_done(name, r):
            if lines:
                print(f"done {name} {r.episode} {int(r.success)}", file=sys.stderr, flush=True)
            done["n"] += 1
            done["ok"] += int(r.success)
            bar.update(job, completed=done["n"], info=f"{name} | success so far {done['ok']}/{done['n']}")

        results, info = engines[engine](spec, on_done=on_done, address=address)
    measured = LatencyProfile("measured", info["latency_s_intercept"], info["latency_s_per_nfe"], "timed in this run")
    profiles = profiles_for(measured, chosen)
    headline = chosen.name if isinstance(chosen, LatencyProfile) else chosen
    summary, ref = summarize_methods(results, info["control_hz"], reference, profiles, headline)
    info["latency_profiles"] = {n: {"prefix_ms": 1000 * p.prefix_s, "step_ms": 1000 * p.step_s, "source": p.source}
                                for n, p in profiles.items()}
    note = seeds_note(seed_list, spec.episodes)
    doc = {"task": task, "sim": kind, "sampler": str(sampler), "episodes": len(spec.episodes),
           "episodes_finished": min(info["episodes_finished"].values(), default=0), "eval_seeds": seed_list,
           "env_seeds": [s for _, s in spec.episodes], "info": info, "methods": summary, "reference": ref}
    write_eval_log(out_dir, results, doc, force=force)
    if report_dir is not None and not info["interrupted"]:
        for path in write_eval_reports(report_dir, task, summary, info, results, fixed_grid, ref, note, label, str(sampler)):
            out.print(f"report -> {path}")
    for n, m in summary.items():
        out.print(f"{n:>20}: success {m['success']:.2f} [{m['ci'][0]:.2f}, {m['ci'][1]:.2f}]  rel NFE {m['rel_nfe']:.3f}"
                  f"  K {m['mean_K']:.1f}  C {m['mean_C']:.1f}  time {m['time_s']:.2f}s ({headline})")
    out.print(f"eval log -> {out_dir}")
    if info["interrupted"]:
        out.print(f"[yellow]interrupted: wrote the {doc['episodes_finished']} episodes per method finished so far[/]")
        raise typer.Exit(130)
