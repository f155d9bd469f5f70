"""The big reader fuzz (issue 34 item 3): N seeded cases of tests/fuzz_readers.py, written up as reports/fuzz.json and
reports/fuzz.md.

    .venv/bin/python scripts/fuzz_readers.py --cases 10000 --seed 34 --report-dir reports
    .venv/bin/python scripts/fuzz_readers.py --seed 34 --replay 1234      # one case again, its record printed

Case i is drawn from ``random.Random(f"{seed}-{i}")``, so a seed and an index name a case exactly. Cases run in a
worker process this one watches: a case past its limit in Python code is a hang the worker records itself (SIGALRM);
one stuck in C code is killed from here after twice the limit and recorded as a hang, and the next case goes on in a
fresh worker; a worker that dies is a crash.
"""

from __future__ import annotations

import argparse
import collections
import json
import multiprocessing as mp
import os
import platform
import re
import shutil
import statistics
import sys
import tempfile
import time
from importlib import metadata
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
TESTS = REPO / "tests"  # the fuzz is test tooling: tests/fuzz_readers.py and tests/fuzz_mutations.py
sys.path.insert(0, str(TESTS))

# What the fuzz found in the readers before their fixes (kept here, so a regenerated fuzz.md keeps the list).
BUGS_FIXED = [
    ("info.json `video_path` with a field of the other version (`{episode_index}` in v3.0)",
     "`KeyError` traceback from `str.format`", "templates checked before use (`data/paths.py`)"),
    ("info.json feature `dtype` a list; an index column (`episode_index`) declared an image",
     "`TypeError` (unhashable) / `KeyError` (a field twice in the schema)",
     "every feature must be a {dtype: str, shape: [ints]}; image keys may not be index/state/action columns"),
    ("info.json `fps` 0, NaN or missing", "accepted: a store with fps 0", "refused: a finite number > 0"),
    ("an image feature declaring 100000x100000", "accepted; `MemoryError` (140 GiB) when frames were read",
     "sides capped at 16384 at ingest and in the manifest; frame buffers sized after the first frame decodes"),
    ("JSON nested 100,000 deep (info.json, stats.json, manifest.json)", "`RecursionError` traceback",
     "refused: nested too deeply (`tables.read_json`)"),
    ("episodes.jsonl / tasks.jsonl fields of another type (a list, a string, a bool), a line that is not an object, "
     "a file that is not UTF-8", "`TypeError` / `ValueError` / `UnicodeDecodeError` / polars `SchemaError`",
     "typed JSON-lines reader (`data/lerobot_meta.py`)"),
    ("tasks.parquet `task_index` as bools, or one index twice", "accepted; `ValueError` in `Store.tasks_of` later",
     "integer, unique task indices; task strings must be strings"),
    ("per-episode stats of another type or size, NaN in stats.json", "`TypeError`/`ValueError` in the aggregation",
     "stats of the used features checked: the feature's size, finite, std >= 0, count > 0"),
    ("meta/episodes `from_timestamp` NaN, chunk/file index null", "accepted (frames pointing nowhere) / `TypeError`",
     "typed, finite columns (`tables.int_column`, `float_column`)"),
    ("a `next.*` column of strings; data files disagreeing on a column's type; a column in some files only",
     "`ArrowInvalid` traceback / nulls in the store", "one number per frame, one schema across files"),
    ("a listed file that is a dangling symlink", "exit 3 (environment fault) for bad input",
     "refused as a broken symlink (exit 2); a file removed mid-read is still a fault"),
    ("store manifest.json: not UTF-8, `fps`/`stats`/`tasks`/`source`/`media` missing or ill-typed, NaN stats",
     "`UnicodeDecodeError`, `KeyError`, `TypeError`, `ValueError` in Store's properties",
     "manifest checked when the store opens (`data/store_check.py`)"),
    ("store frames.parquet: state as strings or bools, all-null rows, a column twice, null task_index",
     "`AttributeError` (flatten), a (31, 0) state array read back silently, polars `DuplicateError`, `ValueError`",
     "schema checked at open against the manifest; nulls and non-finite values refused when read"),
    ("store episodes.parquet: row ranges that do not tile the frames, float row bounds; frames reordered",
     "read back silently out of step / `IndexError` in the frame reader",
     "episode table and frame order checked at open"),
    ("store images.parquet: `@file` / `@ts` of another type", "`TypeError` while decoding",
     "column types checked; a frame may only name a video the manifest lists"),
    ("a bit flip in a store's data page", "read back as other numbers", "store tables written with page CRCs, "
     "verified on every read (stores from before still read)"),
    ("a bit flip leaving non-UTF-8 bytes in a store table's Arrow schema metadata (the first 10,000-case run, seed 34 "
     "case 8549, after the fixes above)",
     "a Rust panic in polars (`PanicException`, a BaseException past every `except Exception`): the worker died",
     "the unused Arrow metadata dropped before polars sees a table; a polars panic is one refusal"),
]


def _worker(conn, seed: str, start: int, stop: int, timeout: float, work: str, fixtures: str) -> None:
    log = os.open(os.path.join(work, "worker.log"), os.O_WRONLY | os.O_CREAT | os.O_APPEND)
    os.dup2(log, 1)
    os.dup2(log, 2)  # the decoders' and libraries' chatter
    import warnings

    warnings.simplefilter("ignore")
    from fuzz_mutations import RandomChooser
    from fuzz_readers import Fuzzer

    fz = Fuzzer(Path(fixtures), Path(tempfile.mkdtemp(prefix="w-", dir=work)))
    conn.send(("ready",))
    for i in range(start, stop):
        conn.send(("start", i))
        r = fz.case(RandomChooser(f"{seed}-{i}"), timeout)
        conn.send(("done", r | {"i": i}))
    conn.send(("end",))


def run(cases: int, seed: str, timeout: float, work: Path, fixtures: Path, progress_every: int = 500) -> list[dict]:
    ctx = mp.get_context("spawn")
    results: list[dict] = []
    i, t0 = 0, time.time()
    while i < cases:
        parent, child = ctx.Pipe()
        proc = ctx.Process(target=_worker, args=(child, seed, i, cases, timeout, str(work), str(fixtures)), daemon=True)
        proc.start()
        child.close()
        if not parent.poll(600) or parent.recv() != ("ready",):
            proc.kill()
            raise SystemExit("fuzz worker did not start (see worker.log in the work folder)")
        current = None
        while True:
            if not parent.poll(2 * timeout + 5 if current is not None else 120):
                proc.kill()
                proc.join()
                results.append({"i": current, "outcome": "hang", "error": f"stuck past {2 * timeout + 5:g} s (killed)"})
                i = (current if current is not None else i) + 1
                break
            try:
                msg = parent.recv()
            except EOFError:
                proc.join()
                if current is not None:
                    results.append({"i": current, "outcome": "crash", "error": f"worker died (exit {proc.exitcode})"})
                    i = current + 1
                break
            if msg[0] == "start":
                current = msg[1]
            elif msg[0] == "done":
                results.append(msg[1])
                i, current = msg[1]["i"] + 1, None
                if i % progress_every == 0:
                    c = collections.Counter(r["outcome"] for r in results)
                    print(f"{i}/{cases} cases, {time.time() - t0:.0f} s: {dict(c)}", flush=True)
            else:
                proc.join()
                break
    return results


def summarize(results: list[dict], seed: str, timeout: float, wall: float, work: Path) -> dict:
    from fuzz_readers import FAIL, KINDS, PASS

    from eqrl_offline.numerics import host_cpu

    outcomes = collections.Counter(r["outcome"] for r in results)
    by_kind: dict = {}
    for r in results:
        for k in sorted(set(r.get("kinds", ["?"]))):
            row = by_kind.setdefault(f"{r.get('target', '?')}/{k}", collections.Counter())
            row["cases"] += 1
            row[r["outcome"] if r["outcome"] in PASS else "failures"] += 1
    by_target = collections.defaultdict(collections.Counter)
    for r in results:
        by_target[f"{r.get('target', '?')}/{r.get('fixture', '?')}"][r["outcome"]] += 1
    refusals = collections.Counter()
    for r in results:
        if r["outcome"] == "refused":
            what = r["error"].split(": ", 1)[-1]
            what = re.sub(r"(?<![A-Za-z])'[^']*'|\[[^\]]*\]|(?<![A-Za-z\d])-?\d+(\.\d+)?(e[-+]?\d+)?", "…", what)
            refusals[what.removesuffix("; re-run …")[:110]] += 1
    secs = sorted(r["seconds"] for r in results if "seconds" in r)
    valid = [r for r in results if r.get("valid")]
    order = [f"{t}/{k}" for t in ("dataset", "store") for k in KINDS[t]]
    return {
        "cases": len(results),
        "seed": seed,
        "case_time_limit_s": timeout,
        "wall_s": round(wall, 1),
        "cases_per_s": round(len(results) / wall, 1) if wall else None,
        "machine": {"cpu": host_cpu(), "cores": os.cpu_count(), "platform": platform.platform(),
                    "python": platform.python_version(), "work_dir": str(work.parent),
                    **{p: _version(p) for p in ("pyarrow", "polars", "numpy", "lerobot", "av")}},
        "outcomes": {o: outcomes.get(o, 0) for o in (*PASS, *FAIL)},
        "failures": sum(outcomes.get(o, 0) for o in FAIL),
        "refused_at": dict(collections.Counter(r.get("stage") for r in results if r["outcome"] == "refused")),
        "valid_rewrites": {"cases": len(valid), "clean_and_equal": sum(r["outcome"] == "clean" for r in valid)},
        "by_target": {k: dict(v) for k, v in sorted(by_target.items())},
        "by_kind": {k: dict(by_kind[k]) for k in order if k in by_kind},
        "seconds_per_case": {"median": round(statistics.median(secs), 4), "p99": round(secs[int(0.99 * (len(secs) - 1))], 4),
                             "max": round(secs[-1], 4)} if secs else {},
        "top_refusals": refusals.most_common(15),
        "failure_examples": [r for r in results if r["outcome"] in FAIL][:40],
    }


def _version(pkg: str) -> str | None:
    try:
        return metadata.version(pkg)
    except metadata.PackageNotFoundError:
        return None


def markdown(doc: dict) -> str:
    o = doc["outcomes"]
    m = doc["machine"]
    lines = [
        "# Reader fuzz (issue 34 item 3)",
        "",
        f"{doc['cases']:,} cases, seed `{doc['seed']}`, {doc['wall_s']:.0f} s wall ({doc['cases_per_s']} cases/s), "
        f"{doc['case_time_limit_s']:g} s limit per case; {m['cpu']}, {m['cores']} cores, Python {m['python']}, "
        f"pyarrow {m['pyarrow']}, polars {m['polars']}, lerobot {m['lerobot']}. Made by "
        f"`scripts/fuzz_readers.py` (`make bench`); the bounded run in `make test` is `tests/test_fuzz_readers.py`.",
        "",
        "A case copies a real fixture (`lerobot_v30_video`, `lerobot_v21_tiny`) and mutates it (1-3 mutations), then "
        "ingests it with `eqrl ingest`'s library call into a fresh `--out` and reads the store back through `Store` "
        "(states, actions, episodes, tasks, chunk windows, every decoded frame); or mutates a copy of a store ingested "
        "from one and reads that back. It must end **clean** (the store reads back consistent with its manifest) or "
        "**refused** (one `EqrlError` line, nothing at `--out`, no `.NAME.tmp-*` left). Mutations that keep the data "
        "valid (rows reordered, other row groups, a data file split in two, an in-root symlink, blank JSON lines) must "
        "end clean *and* read back equal to the pristine store, else they count as `wrong`.",
        "",
        f"**Failures: {doc['failures']}** (traceback {o['traceback']}, hang {o['hang']}, partial {o['partial']}, "
        f"inconsistent {o['inconsistent']}, wrong {o['wrong']}, fault {o['fault']}, bad message {o['bad_message']}, "
        f"crash {o['crash']}). Clean {o['clean']:,}, refused {o['refused']:,} "
        f"(at ingest {doc['refused_at'].get('ingest', 0):,}, at read {doc['refused_at'].get('read', 0):,}); "
        f"valid rewrites clean and equal: {doc['valid_rewrites']['clean_and_equal']} of "
        f"{doc['valid_rewrites']['cases']}. Per case: median {doc['seconds_per_case'].get('median', 0) * 1000:.0f} ms, "
        f"p99 {doc['seconds_per_case'].get('p99', 0) * 1000:.0f} ms, max {doc['seconds_per_case'].get('max', 0):.2f} s.",
        "",
        "| target / mutation kind | cases | clean | refused | failures |",
        "|---|---:|---:|---:|---:|",
    ]
    for k, v in doc["by_kind"].items():
        lines.append(f"| {k} | {v.get('cases', 0)} | {v.get('clean', 0)} | {v.get('refused', 0)} | {v.get('failures', 0)} |")
    lines += ["", "A case with several mutations counts under each of its kinds.", "",
              "| target / fixture | " + " | ".join(o) + " |", "|---|" + "---:|" * len(o)]
    for k, v in doc["by_target"].items():
        lines.append(f"| {k} | " + " | ".join(str(v.get(x, 0)) for x in o) + " |")
    lines += ["", "Most common refusals (quoted names and numbers elided):", ""]
    lines += [f"- {n} × {msg}" for msg, n in doc["top_refusals"][:10]]
    lines += ["", "## Bugs the fuzz found, and their fixes", "", "| input | was | now |", "|---|---|---|"]
    lines += [f"| {a} | {b} | {c} |" for a, b, c in BUGS_FIXED]
    lines += ["", "Each has a deterministic case in `tests/test_fuzz_readers.py` (the template ones in "
              "`tests/test_dataset_security.py`). Replay any case of this run with "
              f"`scripts/fuzz_readers.py --seed {doc['seed']} --replay I`.", ""]
    if doc["failure_examples"]:
        lines += ["## Failures", ""] + [f"- case {r.get('i')}: {r['outcome']}: {r.get('error', '')[:200]} "
                                        f"({'; '.join(r.get('mutations', []))[:200]})" for r in doc["failure_examples"]]
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", type=int, default=10_000)
    ap.add_argument("--seed", default="34")
    ap.add_argument("--timeout", type=float, default=10.0, help="seconds per case before it counts as a hang")
    ap.add_argument("--report-dir", type=Path, default=REPO / "reports")
    ap.add_argument("--fixtures", type=Path, default=TESTS / "fixtures")
    ap.add_argument("--replay", type=int, default=None, help="run case I of --seed alone and print its record")
    a = ap.parse_args()
    shm = Path("/dev/shm")
    work = Path(tempfile.mkdtemp(prefix="eqrl-fuzz-", dir=shm if shm.is_dir() and os.access(shm, os.W_OK) else None))
    try:
        if a.replay is not None:
            from fuzz_mutations import RandomChooser
            from fuzz_readers import Fuzzer

            r = Fuzzer(a.fixtures, work).case(RandomChooser(f"{a.seed}-{a.replay}"), a.timeout)
            print(json.dumps(r, indent=2, default=str))
            return
        t0 = time.time()
        results = run(a.cases, a.seed, a.timeout, work, a.fixtures)
        doc = summarize(results, a.seed, a.timeout, time.time() - t0, work)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    sys.path.insert(0, str(REPO))
    from eqrl_offline.fsutil import write_json_atomic, write_text_atomic

    a.report_dir.mkdir(parents=True, exist_ok=True)
    write_json_atomic(a.report_dir / "fuzz.json", doc)
    write_text_atomic(a.report_dir / "fuzz.md", markdown(doc))
    print(f"{doc['cases']} cases: {doc['outcomes']}; failures {doc['failures']} -> {a.report_dir}/fuzz.md")
    if doc["failures"]:
        sys.exit(1)


if __name__ == "__main__":
    main()
