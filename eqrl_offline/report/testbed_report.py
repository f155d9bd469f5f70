"""``testbed.md`` + ``testbed.json``: the four testbed criteria per task and sampler (analysis/testbed.py computes)."""

from __future__ import annotations

from pathlib import Path

from eqrl_offline.fsutil import write_json_atomic, write_text_atomic

RULES = {
    "a": "success(K0, C0) ≥ {a}",
    "b": "success(K0, C0) − max(success(1, C0), success(2, C0)) ≥ {b}",
    "c": "max_K success(K, C0) − success(K0, C0) ≤ {c}",
    "d": "max_C success(K0, C) − min_C success(K0, C) ≥ {d}",
}


def _mark(c: dict) -> str:
    return f"{c['value']:.2f} {'✓' if c['pass'] else '✗'}"


def write_testbed_report(out_dir: Path, doc: dict, notes: list[str] | None = None) -> Path:
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    th = doc["thresholds"]
    lines = ["# Testbed: is cutting compute costly here?", "",
             f"Each row is one frozen sampler on one task, judged on its fixed-schedule table (closed-loop success at "
             f"each fixed (K, C), held-out seeds) at the preset's base schedule (K0, C0) = ({doc['k0']}, {doc['c0']}).", ""]
    lines += [f"- **({k})** {rule.format(**th)}" for k, rule in RULES.items()]
    lines += ["", "| task | sampler | (a) base | (b) few-step drop | (c) gap to best K | (d) C spread | all four | table |",
              "|---|---|---|---|---|---|---|---|"]
    for task, rows in doc["tasks"].items():
        for sampler, r in rows.items():
            c = r["criteria"]
            lines.append(f"| {task} | {sampler} | {_mark(c['a'])} | {_mark(c['b'])} | {_mark(c['c'])} | {_mark(c['d'])} | "
                         f"{'**pass**' if r['pass'] else 'fail'} | `{r['table']}` |")
    if notes:
        lines += [""] + notes
    write_json_atomic(out_dir / "testbed.json", doc)
    path = out_dir / "testbed.md"
    write_text_atomic(path, "\n".join(lines) + "\n")
    return path
