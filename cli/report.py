"""``eqrl report schedule SOURCE`` (and ``eqrl report scores``): diagnostics reports."""

from __future__ import annotations

from pathlib import Path

import typer

from .common import handles_errors, out

report_app = typer.Typer(no_args_is_help=True, help="Reports from eval logs and score tables.")


@report_app.command("schedule")
@handles_errors
def schedule_cmd(
    source: Path = typer.Argument(..., help="an eval output dir, or a store with --adaptor/--sampler/--scores"),
    out_dir: Path = typer.Option(Path("reports"), "--report-dir", help="where schedule-<task>.md/.json go"),
    adaptor: Path = typer.Option(None, "--adaptor", help="offline: adaptor dir"),
    sampler: Path = typer.Option(None, "--sampler", help="offline: sampler dir"),
    scores: Path = typer.Option(None, "--scores", help="offline: scores.parquet of the store (proxy hardness)"),
) -> None:
    """Per difficulty decile and task phase: mean K, mean C, amortized NFE, success; Spearman s~K, s~C."""
    from eqrl_offline.analysis.schedule import write_offline_schedule_report, write_schedule_report
    from eqrl_offline.errors import EqrlError
    from eqrl_offline.naming import task_slug

    out_dir.mkdir(parents=True, exist_ok=True)
    if (source / "manifest.json").is_file():
        if adaptor is None or sampler is None or scores is None:
            raise EqrlError(source, "a store needs --adaptor, --sampler and --scores for offline schedule diagnostics")
        t = write_offline_schedule_report(source, adaptor, sampler, scores, out_dir)
        c = t["correlations"]
        out.print(f"offline: Spearman s~K {c['s_K']:+.2f}, s~C {c['s_C']:+.2f}, q_std~proxy hardness {c['q_std_vs_proxy_hardness']:+.2f}")
        return
    doc = write_schedule_report(source, out_dir)
    for m, t in doc["methods"].items():
        out.print(f"{m:>16}: Spearman s~K {t['correlations']['s_K']:+.2f}, s~C {t['correlations']['s_C']:+.2f} "
                  f"over {t['queries']} queries")
    out.print(f"report -> {out_dir / ('schedule-' + task_slug(doc['task']) + '.md')}")


@report_app.command("scores")
@handles_errors
def scores_cmd(
    scores: Path = typer.Argument(..., help="scores.parquet written by 'eqrl score'"),
    store: Path = typer.Option(..., "--store", help="the store that was scored"),
    out_dir: Path = typer.Option(Path("reports"), "--report-dir", help="where scores-<store>.md goes"),
    fidelity: Path = typer.Option(None, "--fidelity", help="base-schedule-<task>.json: also write proxy-fidelity-<task>.md/.json"),
) -> None:
    """The analysis report of a scores table (and the proxy-fidelity report)."""
    from eqrl_offline.analysis.scores import scores_report
    from eqrl_offline.data import Store

    path = scores_report(scores, Store(store), out_dir)
    out.print(f"report -> {path}")
    if fidelity is not None:
        from eqrl_offline.analysis.fidelity import write_fidelity_report

        doc = write_fidelity_report(scores, fidelity, out_dir)
        out.print(f"proxy fidelity default: {doc['default']} ({doc['variants'][doc['default']]:+.2f})")
