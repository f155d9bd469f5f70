"""``testbed.md`` + ``testbed.json``: the four testbed criteria per task and sampler (analysis/testbed.py computes)."""

from __future__ import annotations

from pathlib import Path

from eqrl_offline.fsutil import write_json_atomic, write_text_atomic

RULES = {
    "a": "success(K0, C0) ≥ {a}",
    "b": "success(K0, C0) − max(success(1, C0), success(2, C0)) ≥ {b}",
    "c": "max_K success(K, C0) − success(K0, C0) ≤ {c}",
    "d": "max_C success(K0, C) − min_C success(K0, C) ≥ {d}",
    "e": "a privileged phase schedule beats every uniform cell at no more NFE, and their time-sharing hull at its NFE, "
         "by ≥ {e} (p < 0.05 split over the two latents, ≥ 100 held-out episodes each; `headroom-<task>.md`)",
    "dsrl": "below the ceiling: DSRL at (K0, C0), the mean over its training seeds, in [{dsrl[0]:.2f}, {dsrl[1]:.2f}]; "
            "a headline task passes (a)-(e) and this",
}


def _mark(c: dict) -> str:
    if "value" not in c:
        return "not measured"
    mark = "✓" if c["pass"] else "✗"
    return f"{c['value']:+.2f}, p = {c['p']:.2g} {mark}" if "p" in c else f"{c['value']:.2f} {mark}"


def _ceiling(c: dict | None) -> str:
    if not c or not c.get("measured"):
        return "not measured"
    seeds = " / ".join(f"{v:.2f}" for v in c["per_seed"].values())
    return f"{c['value']:.2f} ({seeds}) {'✓' if c['pass'] else '✗'}"


def _other_bases(doc: dict) -> dict[str, tuple[int, int]]:
    return {t: (r["k0"], r["c0"]) for t, rows in doc["tasks"].items() for r in rows.values()
            if (r["k0"], r["c0"]) != (doc["k0"], doc["c0"])}


def write_dsrl_records(out_dir: Path, records: list[tuple[str, dict]]) -> None:
    """Each DSRL eval folder's figures (``analysis/testbed.dsrl_record``: file name, record) into ``out_dir``, where
    ``--dsrl`` reads them back, so the report recomputes from its folder alone."""
    from eqrl_offline.fsutil import write_json_atomic

    for name, record in records:
        write_json_atomic(Path(out_dir) / name, record)


def write_testbed_report(out_dir: Path, doc: dict, notes: list[str] | None = None) -> Path:
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    th = doc["thresholds"]
    lines = ["# Testbed: is cutting compute costly here?", "",
             f"Each row is one frozen sampler on one task, judged on its fixed-schedule table (closed-loop success at "
             f"each fixed (K, C), held-out seeds) at the preset's base schedule (K0, C0) = ({doc['k0']}, {doc['c0']})"
             + ("" if not _other_bases(doc) else ", except where the row names its own (the paper's base of that "
                "benchmark: " + ", ".join(f"{t} ({k}, {c})" for t, (k, c) in _other_bases(doc).items()) + ")") + ".", ""]
    lines += [f"- **({k})** {rule.format(**{'dsrl': (0.3, 0.9), **th})}" for k, rule in RULES.items()]
    lines += ["", "| task | sampler | (a) base | (b) few-step drop | (c) gap to best K | (d) C spread | (a)-(d) | "
              "(e) headroom | (a)-(e) | DSRL (K0, C0) | headline | table |", "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for task, rows in doc["tasks"].items():
        for sampler, r in rows.items():
            c = r["criteria"]
            e = c.get("e", {"measured": False, "pass": False})
            lines.append(f"| {task} | {sampler} | {_mark(c['a'])} | {_mark(c['b'])} | {_mark(c['c'])} | {_mark(c['d'])} | "
                         f"{'**pass**' if r['pass'] else 'fail'} | {_mark(e)} | "
                         f"{'**pass**' if r.get('pass_e') else 'fail'} | {_ceiling(c.get('dsrl'))} | "
                         f"{'**yes**' if r.get('headline') else 'no'} | `{r['table']}` |")
    detail = [(task, sampler, latent, d) for task, rows in doc["tasks"].items() for sampler, r in rows.items()
              for latent, d in r["criteria"].get("e", {}).get("latents", {}).items()]
    if detail:
        lines += ["", "Criterion (e) on held-out episodes: the privileged phase schedule picked on calibration episodes "
                  "against every uniform cell of its latent at no more NFE (the hardest shown) and against their "
                  "time-sharing hull at its NFE (both must pass); beside it, not part of (e), the same schedule against "
                  "the hull of the uniform cells of both latents:", "",
                  "| task | sampler | latent | privileged pick | success @ NFE | hardest uniform cell at ≤ NFE | success @ NFE | "
                  "Δ (Fisher p) | hull | Δ to hull (p) | (e) | Δ to both latents' hull (p) |",
                  "|---|---|---|---|---|---|---|---|---|---|---|---|"]
        for task, sampler, latent, d in detail:
            ph, un = d["phase"], d["uniform"] or {"method": "none", "success": float("nan"), "rel_nfe": float("nan")}
            lines.append(f"| {task} | {sampler} | {'w ~ N(0, I)' if latent == 'gaussian' else 'w = 0'} | "
                         f"`{ph['method']}` | {ph['success']:.2f} @ {ph['rel_nfe']:.3f} | `{un['method']}` | "
                         f"{un['success']:.2f} @ {un['rel_nfe']:.3f} | {d['value']:+.2f} ({d['p']:.2g}) | "
                         f"{d['hull_success']:.2f} | {d['value_hull']:+.2f} ({d['p_hull']:.2g}) | "
                         f"{'pass' if d['pass'] else 'fail'} | "
                         + (f"{d['value_across_latents']:+.2f} ({d['p_across_latents']:.2g}) |"
                            if "value_across_latents" in d else "— |"))
    if notes:
        lines += [""] + notes
    write_json_atomic(out_dir / "testbed.json", doc)
    path = out_dir / "testbed.md"
    write_text_atomic(path, "\n".join(lines) + "\n")
    return path
