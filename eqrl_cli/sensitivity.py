"""``eqrl sensitivity --sim metaworld:<task> --sampler DIR [--adaptor DIR] [--report-dir DIR]``."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from .common import handles_errors, out
from .options import (
    HELP,
    Cameras,
    Episodes,
    Numerics,
    RawUnits,
    SamplerDir,
    TrustRemoteCode,
    Workers,
    existing,
    file_label,
    int_tuple,
)


@handles_errors
def sensitivity_cmd(
    sim: Annotated[str, typer.Option("--sim", help=HELP["--sim"])],
    sampler: SamplerDir,
    adaptor: Annotated[Path | None, typer.Option("--adaptor", help=HELP["--adaptor"])] = None,
    episodes: Episodes = 10,
    eval_seed: Annotated[int, typer.Option("--eval-seed", min=0, help="eval seed index of the held-out base episodes "
                                           "(the fixed-schedule tables use 0)")] = 3,
    rollouts: Annotated[int, typer.Option("--rollouts", help="rollouts per branch and state (1..999)")] = 8,
    per_episode: Annotated[int | None, typer.Option("--per-episode", help="branch only the first N query states "
                                                    "of each episode (default: all)")] = None,
    bounds: Annotated[str | None, typer.Option("--bounds", help="K_MIN,K_MAX,C_MIN,C_MAX of the branches (default: the "
                                               "adaptor's, else the metaworld preset's 2,15,5,40)")] = None,
    base: Annotated[str | None, typer.Option("--base", help=HELP["--base"])] = None,
    workers: Workers = 2,
    name: Annotated[str | None, typer.Option("--name", help=HELP["--name"])] = None,
    raw_units: RawUnits = False,
    trust_remote_code: TrustRemoteCode = False,
    camera: Cameras = [],  # noqa: B006
    report_dir: Annotated[Path, typer.Option("--report-dir", help=HELP["--report-dir"])] = Path("reports"),
    numerics: Numerics = None,
) -> None:
    """Where extra compute pays, measured in simulation: branch every query of held-out base episodes at
    (K_min, C0), (K0, C0), (K_max, C0), (K0, C_min), (K0, C_max), then the base schedule to the end. --adaptor: a
    finished adaptor of this sampler, whose q_std, s(o) and mode (K, C) at every state are set against that ground
    truth; --base defaults to the adaptor's (K0, C0), else 10,20; the report is --report-dir/NAME.md/.json (reports/ by
    default), NAME compute-sensitivity-<task> by default."""
    from eqrl_offline.analysis.compute_sensitivity import measure
    from eqrl_offline.errors import EqrlError
    from eqrl_offline.naming import task_slug
    from eqrl_offline.report.sensitivity_report import write_sensitivity
    from eqrl_offline.sim.cameras import parse_camera_map
    from eqrl_offline.sim.tasks import parse_sim

    kind, task = parse_sim(sim)
    if kind not in ("metaworld", "lerobot"):
        raise EqrlError("--sim", f"{sim!r}: branching restores states by replay on Meta-World and LeRobot's envs only")
    existing(sampler, "--sampler", "sampler folder")
    if adaptor is not None:
        existing(adaptor, "--adaptor", "adaptor folder")
    k0c0 = int_tuple(base, "--base", ("K0", "C0")) if base is not None else None
    bnd = int_tuple(bounds, "--bounds", ("K_MIN", "K_MAX", "C_MIN", "C_MAX")) if bounds is not None else None
    name = file_label(name, "--name") or f"compute-sensitivity-{task_slug(task)}"
    doc = measure(task, sampler, adaptor, base=k0c0, bounds=bnd,
                  episodes=episodes, eval_seed=eval_seed, rollouts=rollouts, per_episode=per_episode, workers=workers,
                  raw_units=raw_units, cameras=parse_camera_map(camera), on_stage=lambda msg: out.print(f"[dim]{msg}[/]"),
                  sim=kind)
    path = write_sensitivity(report_dir, name, doc)
    o = doc["oracle"]
    sp = ", ".join(f"{k} {v:+.2f}" if v is not None else f"{k} n/a" for k, v in doc.get("spearman", {}).items())
    out.print(f"{path}: {doc['states']} states; success from the state by branch "
              + ", ".join(f"{b} {100 * v:.0f} %" for b, v in doc["branch_success"].items())
              + f"; oracle {100 * o['success']:.1f} % at NFE {o['rel_nfe']:.3f}" + (f"; Spearman {sp}" if sp else ""))
