"""``eqrl eval --sim metaworld:<task> --sampler DIR --out DIR``."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import typer

from .common import handles_errors, out, progress


@handles_errors
def eval_cmd(
    sim: str = typer.Option(..., "--sim", help="SIM:TASK, e.g. metaworld:peg-insert-side-v3"),
    sampler: Path = typer.Option(..., "--sampler", help="frozen sampler checkpoint"),
    out_dir: Path = typer.Option(..., "--out", help="eval output folder (summary.json, queries/steps parquet)"),
    method: list[str] = typer.Option([], "--method", help="base | base-zero | fixed:K,C | NAME=ADAPTOR_DIR (repeatable)"),
    fixed_grid: bool = typer.Option(False, "--fixed-grid", help="evaluate the whole fixed-schedule table"),
    grid_k: str = typer.Option("1,2,3,5,10,15", "--grid-k", help="--fixed-grid: the K values of the table (list or a:b range)"),
    grid_c: str = typer.Option("5,10,20,40", "--grid-c", help="--fixed-grid: the C values of the table"),
    episodes: int = typer.Option(50, "--episodes", help="held-out episodes per method and eval seed"),
    seeds: str = typer.Option("0", "--seeds", help="eval seed indices, e.g. 0 or 0,1,2 (held out from training)"),
    workers: int = typer.Option(1, "--workers", help="worker processes"),
    batch_envs: int = typer.Option(25, "--batch-envs", help="envs stepped together per worker (sampler batch)"),
    device: str = typer.Option("cpu", "--device"),
    max_steps: int = typer.Option(500, "--max-steps"),
    reference: str = typer.Option("dsrl", "--reference", help="method the differences are taken against"),
    report_dir: Path = typer.Option(None, "--report-dir", help="also write reports there (e.g. reports/)"),
    no_steps: bool = typer.Option(False, "--no-steps", help="do not write steps.parquet rows"),
    engine: str = typer.Option("local", "--engine", help="local (worker processes) or ray (waves as Ray tasks)"),
    address: str = typer.Option(None, "--address", help="ray: address of an existing cluster"),
) -> None:
    """Closed-loop MuJoCo evaluation: success, amortized NFE and time side by side."""
    from eqrl_offline.errors import EqrlError
    from eqrl_offline.sim.eval_io import write_eval_log
    from eqrl_offline.sim.evaluate import eval_seeds, evaluate, fixed_grid_methods, parse_method, summarize
    from eqrl_offline.sim.metaworld_env import CONTROL_HZ, parse_sim

    kind, task = parse_sim(sim)
    control_hz = CONTROL_HZ
    if kind == "aloha":
        from eqrl_offline.sim.aloha_env import ALOHA_HZ, ALOHA_MAX_STEPS, check_aloha

        check_aloha()
        control_hz = ALOHA_HZ
        max_steps = min(max_steps, ALOHA_MAX_STEPS)
    from eqrl_offline.proxy.score import parse_grid

    grid = fixed_grid_methods(parse_grid(grid_k, "--grid-k"), parse_grid(grid_c, "--grid-c")) if fixed_grid else []
    specs = [parse_method(m) for m in method] + grid
    if not specs:
        raise EqrlError("--method", "no method given; pass --method base (repeatable) or --fixed-grid")
    seed_list = [int(s) for s in seeds.split(",") if s != ""]
    eps = [ep for s in seed_list for ep in eval_seeds(episodes, s)]
    eps = [(i, seed) for i, (_, seed) in enumerate(eps)]
    total = len(eps) * len(specs)
    with progress() as bar:
        job = bar.add_task("eval", total=total, info="")
        done = {"n": 0, "ok": 0}

        lines = os.environ.get("EQRL_PROGRESS_LINES") == "1"

        def on_done(name, r):
            if lines:
                print(f"done {name} {r.episode} {int(r.success)}", file=sys.stderr, flush=True)
            done["n"] += 1
            done["ok"] += int(r.success)
            bar.update(job, completed=done["n"], info=f"{name} | success so far {done['ok']}/{done['n']}")

        results, info = evaluate(task, str(sampler), specs, eps, workers=workers, device=device, max_steps=max_steps,
                                 batch_envs=batch_envs, log_steps=not no_steps, sim=kind, engine=engine,
                                 address=address, on_done=on_done)
    ref = reference if reference in results else None
    ref_m = summarize(results[ref], control_hz) if ref else None
    summary = {n: summarize(r, control_hz, ref_m if n != ref else None) for n, r in results.items()}
    seeds_note = f"eval seeds {seed_list}, env seeds {eps[0][1]}..{eps[-1][1]}" if eps else ""
    doc = {"task": task, "sim": kind, "sampler": str(sampler), "episodes": len(eps), "eval_seeds": seed_list,
           "env_seeds": [s for _, s in eps], "info": info, "methods": summary, "reference": ref}
    write_eval_log(out_dir, results, doc, force=True)
    if report_dir is not None:
        from eqrl_offline.report.eval_report import base_schedule_name, base_schedule_report, eval_report
        from eqrl_offline.sim.eval_io import queries_frame

        report_dir.mkdir(parents=True, exist_ok=True)
        fixed = {n: m for n, m in summary.items() if n.startswith("fixed:")}
        cells = None
        if fixed_grid:
            cells = base_schedule_report(report_dir, task, fixed, info, seeds_note)["cells"]
        elif (prior_path := report_dir / f"{base_schedule_name(task)}.json").is_file():  # the frontier shows earlier cells
            import json

            prior = json.loads(prior_path.read_text())
            cells = prior["cells"] if prior.get("task") == task else None
        others = {n: m for n, m in summary.items() if not n.startswith("fixed:") or not fixed_grid}
        if others:
            first = next((n for n in others if n != ref), next(iter(others)))
            eval_report(report_dir, task, others, queries_frame(results), ref, cells, first, seeds_note)
    for n, m in summary.items():
        out.print(f"{n:>20}: success {m['success']:.2f} [{m['ci'][0]:.2f}, {m['ci'][1]:.2f}]  rel NFE {m['rel_nfe']:.3f}"
                  f"  K {m['mean_K']:.1f}  C {m['mean_C']:.1f}  time {m['time_s']:.2f}s")
    if info["interrupted"]:
        out.print("[yellow]interrupted: wrote the episodes finished so far[/]")
    out.print(f"eval log -> {out_dir}")
