"""``eqrl report schedule SOURCE`` (and ``eqrl report scores``): diagnostics reports."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from .common import handles_errors, out
from .options import HELP, existing, file_label

report_app = typer.Typer(no_args_is_help=True, help="Reports from eval logs and score tables.")


@report_app.command("schedule")
@handles_errors
def schedule_cmd(
    source: Annotated[Path, typer.Argument(help="an eval output dir, or a store with --adaptor/--sampler/--scores")],
    out_dir: Annotated[Path, typer.Option("--report-dir", help=HELP["--report-dir"])] = Path("reports"),
    adaptor: Annotated[Path, typer.Option("--adaptor", help=HELP["--adaptor"])] = None,
    sampler: Annotated[Path, typer.Option("--sampler", help=HELP["--sampler"])] = None,
    scores: Annotated[Path, typer.Option("--scores", help=HELP["--scores"])] = None,
    classifier: Annotated[Path, typer.Option("--classifier", help=HELP["--classifier"])] = None,
) -> None:
    """Per difficulty decile and task phase: mean K, mean C, amortized NFE, success; Spearman s~K, s~C; into
    --report-dir/schedule-<task>.md/.json. Offline (a store): --adaptor, --sampler and --scores (proxy hardness)."""
    from eqrl_offline.analysis.schedule import write_offline_schedule_report, write_schedule_report
    from eqrl_offline.errors import EqrlError
    from eqrl_offline.naming import task_slug

    out_dir.mkdir(parents=True, exist_ok=True)
    if (source / "manifest.json").is_file():
        if adaptor is None or sampler is None or scores is None:
            raise EqrlError(source, "a store needs --adaptor, --sampler and --scores for offline schedule diagnostics")
        if classifier is not None:
            existing(classifier, "--classifier", "classifier folder")
        t = write_offline_schedule_report(source, adaptor, sampler, scores, out_dir, classifier=classifier)
        c = t["correlations"]
        out.print(f"offline: Spearman s~K {c['s_K']:+.2f}, s~C {c['s_C']:+.2f}, q_std~proxy hardness {c['q_std_vs_proxy_hardness']:+.2f}")
        for name, v in t["peer_signals"].items():
            out.print(f"  {name}: Spearman with proxy hardness {v['vs_proxy_hardness']:+.2f}, with q_std {v['vs_q_std']:+.2f}")
        return
    doc = write_schedule_report(source, out_dir)
    for m, t in doc["methods"].items():
        out.print(f"{m:>16}: Spearman s~K {t['correlations']['s_K']:+.2f}, s~C {t['correlations']['s_C']:+.2f} "
                  f"over {t['queries']} queries")
    out.print(f"report -> {out_dir / ('schedule-' + task_slug(doc['task']) + '.md')}")


@report_app.command("scores")
@handles_errors
def scores_cmd(
    scores: Annotated[Path, typer.Argument(help="scores.parquet written by 'eqrl score'")],
    store: Annotated[Path, typer.Option("--store", help="the store that was scored")],
    out_dir: Annotated[Path, typer.Option("--report-dir", help=HELP["--report-dir"])] = Path("reports"),
    name: Annotated[str, typer.Option("--name", help=HELP["--name"])] = None,
    fidelity: Annotated[Path, typer.Option("--fidelity", help=HELP["--fidelity"])] = None,
) -> None:
    """The analysis report of a scores table, --report-dir/scores-NAME.md (NAME: the store folder's name by default),
    and the proxy-fidelity report."""
    from eqrl_offline.analysis.scores import scores_report
    from eqrl_offline.data import Store

    if name is not None:
        file_label(name, "--name")
    path = scores_report(scores, Store(store), out_dir, name=name)
    out.print(f"report -> {path}")
    if fidelity is not None:
        from eqrl_offline.analysis.fidelity import write_fidelity_report

        doc = write_fidelity_report(scores, fidelity, out_dir)
        out.print(f"proxy fidelity: {doc['headline']} {doc['variants'][doc['headline']]:+.2f} (fixed in advance); in-sample "
                  f"best {doc['in_sample_best']} {doc['variants'][doc['in_sample_best']]:+.2f}")


@report_app.command("testbed")
@handles_errors
def testbed_cmd(
    tables: Annotated[list[Path], typer.Argument(help="fixed-schedule tables (base-schedule-*.json from 'eqrl eval --fixed-grid')")],
    out_dir: Annotated[Path, typer.Option("--report-dir", help=HELP["--report-dir"])] = Path("reports"),
    preset: Annotated[str, typer.Option("--preset", help=HELP["--preset"])] = "metaworld",
    headroom: Annotated[list[Path], typer.Option("--headroom", help="headroom-<name>.json ('eqrl report headroom'): "
                                        "criterion (e) of its task and sampler (repeatable)")] = [],  # noqa: B006
    dsrl: Annotated[list[Path], typer.Option("--dsrl", help="an eval folder of DSRL adaptors at (K0, C0), methods dsrl*, one "
                                    "per training seed, or the dsrl-check-*.json the report keeps of one: is the task "
                                    "below the ceiling? (repeatable)")] = [],  # noqa: B006
    task_preset: Annotated[list[str], typer.Option("--task-preset", help="TASK=PRESET: judge TASK's tables at that "
                                                   "preset's (K0, C0), e.g. insertion=paper-aloha (repeatable)")] = [],  # noqa: B006
) -> None:
    """The testbed criteria (a)-(e) of each table: is cutting compute costly on this task and sampler, and can a
    non-uniform schedule beat every uniform cell? Into --report-dir/testbed.md/.json; --preset names the EQRL preset
    whose base schedule (K0, C0) is judged, and --task-preset another for a task of another benchmark."""
    from eqrl_offline.analysis.testbed import dsrl_record, judge_tables, passing_tasks
    from eqrl_offline.eqrl.config import build_config
    from eqrl_offline.report.testbed_report import write_dsrl_records, write_testbed_report

    for h in headroom:
        existing(h, "--headroom", "headroom report")
    for d in dsrl:
        existing(d, "--dsrl", "eval folder")
    from eqrl_offline.errors import EqrlError

    cfg = build_config(preset)
    bases = {}
    for item in task_preset:
        task, sep, name = item.partition("=")
        try:
            if not sep or not task:
                raise ValueError
            b = build_config(name)
        except (ValueError, EqrlError):
            raise EqrlError("--task-preset", f"{item!r} is not TASK=PRESET with a known preset, e.g. "
                                             "insertion=paper-aloha") from None
        if task in bases:
            raise EqrlError("--task-preset", f"{task!r} is given twice")
        bases[task] = (b.k0, b.c0)
    doc = judge_tables(tables, cfg.k0, cfg.c0, headroom, dsrl, bases)
    path = write_testbed_report(out_dir, doc)
    write_dsrl_records(out_dir, [dsrl_record(d, cfg.k0, cfg.c0, bases) for d in dsrl if Path(d).is_dir()])
    for task, rows in doc["tasks"].items():
        for sampler, r in rows.items():
            marks = " ".join(f"({k}) {v['value']:.2f}{'' if v['pass'] else '✗'}" if "value" in v else f"({k}) -"
                             for k, v in r["criteria"].items())
            out.print(f"{task:>22} {sampler:>10}: {'pass' if r['pass'] else 'FAIL'}  {marks}")
    out.print(f"{len(passing_tasks(doc))} task(s) pass (a)-(d), {len(passing_tasks(doc, 'e'))} (a)-(e), "
              f"{len(passing_tasks(doc, 'headline'))} also below the ceiling; report -> {path}")


@report_app.command("headroom")
@handles_errors
def headroom_cmd(
    calibration: Annotated[list[Path], typer.Argument(help="the calibration eval folder(s): fixed:/fixed-zero: cells and "
                                            "phase:/phase-zero: candidates, each latent's on the same episodes")],
    held_out: Annotated[list[Path], typer.Option("--held-out", help="eval folder(s) of the picks on other seeds: criterion "
                                        "(e) (repeatable)")] = [],  # noqa: B006
    name: Annotated[str, typer.Option("--name", help=HELP["--name"])] = None,
    out_dir: Annotated[Path, typer.Option("--report-dir", help=HELP["--report-dir"])] = Path("reports"),
    picks: Annotated[bool, typer.Option("--picks", help="print the calibration's picks as --method arguments, one per "
                               "line, and write nothing")] = False,
) -> None:
    """Criterion (e): does a privileged phase schedule beat the best uniform cell at no more NFE? Into
    --report-dir/headroom-NAME.md/.json (NAME with --held-out)."""
    from eqrl_offline.analysis.headroom import headroom_doc, held_out_methods, pick_nfe
    from eqrl_offline.errors import EqrlError
    from eqrl_offline.report.headroom_report import write_headroom_report

    for c in calibration:
        existing(c, "CALIBRATION", "eval folder")
    for h in held_out:
        existing(h, "--held-out", "eval folder")
    file_label(name, "--name")
    if not picks and (not held_out or name is None):
        raise EqrlError("--held-out", "the report needs --held-out DIR and --name NAME (or --picks to print the picks)")
    doc = headroom_doc(calibration, [] if picks else held_out)
    if picks:  # each latent's cells up to the dearest pick of either latent, for the comparison across latents
        top = max(pick_nfe(e["pick"]) for e in doc["latents"].values())
        for e in doc["latents"].values():
            for m in dict.fromkeys(held_out_methods(e["pick"]) + held_out_methods(e["pick"], top)):
                print(m)
        return
    path = write_headroom_report(out_dir, name, doc)
    for latent, e in doc["latents"].items():
        h = e["held_out"]
        c = h["criterion"]
        out.print(f"{latent:>8}: {h['phase']['method']} {h['phase']['success']:.2f} at {h['phase']['rel_nfe']:.3f} vs "
                  f"{h['uniform']['method']} {h['uniform']['success']:.2f} at {h['uniform']['rel_nfe']:.3f}: "
                  f"{c['value']:+.2f}, p = {c['p']:.3g}; vs the uniform hull {c['value_hull']:+.2f}, p = "
                  f"{c['p_hull']:.3g}: (e) {'pass' if c['pass'] else 'fail'}")
    out.print(f"report -> {path}")


@report_app.command("finetune")
@handles_errors
def finetune_cmd(
    runs: Annotated[list[Path], typer.Argument(help="finished 'eqrl finetune' folders (each with curve.json)")],
    name: Annotated[str, typer.Option("--name", help=HELP["--name"])] = "finetune",
    out_dir: Annotated[Path, typer.Option("--report-dir", help=HELP["--report-dir"])] = Path("reports"),
) -> None:
    """Does fine-tuning the flow weights learn? Start and final success per run, and per method over its seeds, into
    --report-dir/NAME.md/.json (NAME: finetune by default)."""
    from eqrl_offline.analysis.finetune import read_run, summarize_runs
    from eqrl_offline.report.finetune_report import write_finetune_report

    for r in runs:
        existing(r, "RUNS", "fine-tuning folder")
    file_label(name, "--name")
    docs = [read_run(r) for r in runs]
    path = write_finetune_report(out_dir, name, docs, summarize_runs(docs))
    out.print(f"-> {path}")


@report_app.command("steps")
@handles_errors
def steps_cmd(
    scores: Annotated[Path, typer.Argument(help="scores.parquet written by 'eqrl score' (with K_few and K0 at C0)")],
    name: Annotated[str, typer.Option("--name", help=HELP["--name"])],
    out_dir: Annotated[Path, typer.Option("--report-dir", help=HELP["--report-dir"])] = Path("reports"),
    k_few: Annotated[int, typer.Option("--k-few", min=1, help="the few-step K compared with K0")] = 2,
    preset: Annotated[str, typer.Option("--preset", help=HELP["--preset"])] = "metaworld",
) -> None:
    """Where the offline training reward prefers K0 over few steps, and whether that tracks the proxy hardness: into
    --report-dir/step-preference-NAME.md/.json; --preset gives (K0, C0) and the proxy reward's weights."""
    from eqrl_offline.analysis.step_preference import step_preference
    from eqrl_offline.eqrl.config import build_config
    from eqrl_offline.proxy.metrics import ProxyConfig
    from eqrl_offline.proxy.score import read_meta, read_scores
    from eqrl_offline.report.step_preference_report import write_step_preference

    file_label(name, "--name")
    cfg = build_config(preset)
    meta = read_meta(scores)
    proxy = ProxyConfig(cfg.proxy_reward_scale, cfg.proxy_success_threshold, cfg.proxy_drift_weight)
    doc = step_preference(read_scores(scores), k_few, cfg.k0, cfg.c0, int(meta["horizon"]), proxy)
    doc.update(scores=str(scores), store=meta.get("store"), sampler_id=meta.get("sampler_id"), task=name)
    path = write_step_preference(out_dir, f"step-preference-{name}", doc)
    out.print(f"K0 beats K={k_few} in {doc['frac_more_steps_better']:.1%} of {doc['states']} states "
              f"({doc['frac_more_steps_better_best_draw']:.1%} with the best draw); Spearman with proxy hardness "
              f"{doc['spearman_gain_vs_proxy_hardness']:+.2f}; report -> {path}")


@report_app.command("frontier")
@handles_errors
def frontier_cmd(
    table: Annotated[Path, typer.Argument(help="the task's fixed-schedule table (base-schedule-*.json from 'eqrl eval --fixed-grid')")],
    evals: Annotated[list[Path], typer.Option("--eval", help="an eval folder on the same task and seeds (repeatable): its "  # noqa: B008
                                     "peers (bid:, aac:) and adaptors join the frontier")] = [],  # noqa: B006
    out_dir: Annotated[Path, typer.Option("--report-dir", help=HELP["--report-dir"])] = Path("reports"),
    name: Annotated[str, typer.Option("--name", help=HELP["--name"])] = None,
) -> None:
    """Fixed cells, training-free peers and adaptors on one success–NFE frontier, each against the best fixed cell
    at no more NFE: --report-dir/NAME.md/.json/.png, NAME frontier-<task> by default."""
    from eqrl_offline.analysis.frontier import frontier
    from eqrl_offline.naming import task_slug
    from eqrl_offline.report.frontier_report import write_frontier

    from .options import existing

    existing(table, "TABLE", "fixed-schedule table")
    for e in evals:
        existing(e, "--eval", "eval folder")
    doc = frontier(table, evals)
    name = file_label(name, "--name") or f"frontier-{task_slug(doc['task'])}"
    path = write_frontier(out_dir, name, doc)
    front = [p["name"] for p in doc["points"] if p["on_frontier"]]
    out.print(f"{len(doc['points'])} points, on the frontier: {', '.join(front)}; report -> {path}")
