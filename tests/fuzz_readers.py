"""The reader fuzz: mutate a copy of a real LeRobot fixture and ingest it into a fresh --out (``eqrl ingest``'s
``eqrl_offline.data.ingest``), or mutate a copy of a store ingested from one and read it back (``Store``).

Every case must end **clean** (the store opens and reads back, consistent with its own manifest) or **refused** (one
``EqrlError`` naming a file or flag, with nothing left at --out). Failures: ``traceback`` (any other exception),
``hang`` (over the per-case time limit), ``partial`` (anything at --out or a ``.NAME.tmp-*`` sibling after a refusal),
``inconsistent`` (read back, disagreeing with its manifest), ``wrong`` (a rewrite that keeps the data valid, such as
rows reordered, other row groups, a file split in two or an in-root symlink, was refused or read back different from
the pristine store), ``fault`` (an environment fault for bad input), ``bad_message`` (an empty or runaway message) and
``crash`` (the process died; the big run's parent sees it).

Used by tests/test_fuzz_readers.py (hypothesis, bounded) and scripts/fuzz_readers.py (>= 10,000 seeded cases).
"""

from __future__ import annotations

import contextlib
import faulthandler
import hashlib
import math
import shutil
import signal
import time
import traceback
from pathlib import Path

import numpy as np
from fuzz_layout import (
    break_file,
    edit_info_file,
    edit_manifest,
    poison_store_paths,
    poison_template,
    poison_video_key,
    split_data_file,
    symlink_inside,
    symlink_out,
)
from fuzz_mutations import bitflip, edit_json_file, edit_jsonl_file, edit_parquet_file, truncate

from eqrl_offline.data import ingest, open_store
from eqrl_offline.data.inputs import InputSpec
from eqrl_offline.errors import EqrlError, EqrlFault

FIXTURES = {"v30": "lerobot_v30_video", "v21": "lerobot_v21_tiny"}
PASS = ("clean", "refused")
FAIL = ("traceback", "hang", "partial", "inconsistent", "wrong", "fault", "bad_message", "crash")
KINDS = {
    "dataset": ("truncate", "bitflip", "dtype", "drop_column", "extra_column", "nonfinite", "info", "episodes", "rows",
                "paths"),
    "store": ("truncate", "bitflip", "dtype", "drop_column", "extra_column", "nonfinite", "manifest", "episodes", "rows",
              "paths"),
}
MAX_MESSAGE = 600  # a refusal is one line a person reads: a longer one dumps data


class Hang(BaseException):
    """The per-case time limit passed (a BaseException, so no ``except Exception`` in a reader swallows it)."""


@contextlib.contextmanager
def time_limit(seconds: float):
    """SIGALRM after ``seconds`` raises :class:`Hang` in Python code; a hang in C code is the backstop's (faulthandler
    ends the process after 3x, so a test run fails loudly instead of waiting; the big run's parent kills it sooner)."""

    def on_alarm(signum, frame):  # noqa: ARG001
        raise Hang()

    previous = signal.signal(signal.SIGALRM, on_alarm)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    faulthandler.dump_traceback_later(3 * seconds + 5, exit=True)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        faulthandler.cancel_dump_traceback_later()
        signal.signal(signal.SIGALRM, previous)


# ---- reading a store back --------------------------------------------------------------------------------------------
def read_back(path: Path) -> dict:
    """Everything a later stage reads from a store, checked against the manifest (AssertionError: inconsistent);
    returns what it read, to compare with the pristine store's."""
    s = open_store(path)
    assert math.isfinite(s.fps) and s.fps > 0, s.fps
    states, actions = s.states(), s.actions()
    n = len(states)
    assert states.shape == (n, s.state_dim) and actions.shape == (n, s.action_dim), (states.shape, actions.shape)
    assert n > 0 and np.isfinite(states).all() and np.isfinite(actions).all()
    assert isinstance(s.fingerprint, str)
    for key, dim in (("observation.state", s.state_dim), ("action", s.action_dim)):
        st = s.stats(key)
        assert all(st[k].shape == (dim,) and np.isfinite(st[k]).all() for k in ("mean", "std", "min", "max")), st
    frames, ep = s.frames, s.episodes
    assert frames.height == n, (frames.height, n)
    lo, hi, ln = (ep[c].to_numpy() for c in ("from_row", "to_row", "length"))
    assert ep.height > 0 and lo[0] == 0 and hi[-1] == n and (hi - lo == ln).all() and (lo[1:] == hi[:-1]).all()
    assert (ln > 0).all()
    fi, fe = frames["frame_index"].to_numpy(), frames["episode_index"].to_numpy()  # rows paired with their episodes
    assert (fe == np.repeat(ep["episode_index"].to_numpy(), ln)).all() and (fi == np.arange(n) - np.repeat(lo, ln)).all()
    for e in ep["episode_index"].to_list()[:3]:
        assert len(s.episode_rows(e)) > 0
    end = s.episode_end_rows()
    assert len(end) == n and (end > np.arange(n)).all()
    w = s.chunk_windows(np.arange(n), 4)
    assert w.actions.shape == (n, 4, s.action_dim) and w.mask[:, 0].all()
    assert len(s.tasks_of(np.arange(n))) == n
    spec = InputSpec(images={k: tuple(m["shape"]) for k, m in s.media.items()}, task=False)
    s.check_inputs(spec)
    digests = {}
    for key, m in s.media.items():
        x = s.frames_of(key, np.arange(n))
        assert x.shape == (n, *m["shape"]) and x.dtype == np.uint8, x.shape
        digests[key] = hashlib.sha256(x.tobytes()).hexdigest()
    return {"states": states, "actions": actions, "fps": s.fps, "tasks": s.tasks_of(np.arange(n)), "frames": digests,
            "episodes": ep.select("episode_index", "length").rows()}


def same(a: dict, b: dict) -> bool:
    return all(np.array_equal(a[k], b[k]) if isinstance(a[k], np.ndarray) else a[k] == b[k] for k in a)


# mutations that leave the data as valid as it was (the reader sorts rows, reads any row groups and files, follows
# links inside the root, skips blank lines), and ones that changed nothing: the case must read back as the pristine
VALID = {"dataset": ("rows reversed", "rows shuffled", "rewritten in row groups", " split at row ", "-> inside copy",
                     ": blank", ": reverse"),
         "store": ()}
NOOPS = ("no float column", "no int column", "no rows", "no files", "no data files", "no data file", "nothing to link",
         "no video feature", "no episode tables", "root untouched", "not a regular file", "unreadable already",
         "no numbers", "already linked", "no video media", "no images.parquet", "no video locations", "empty file",
         "features unusable already", "no info", "manifest not a regular file", "unreadable or too short")


def keeps_valid(target: str, mutation: str) -> bool:
    if mutation.endswith(NOOPS) and "skipped" not in mutation:
        return True
    if target == "store":  # the store's own tables in other row groups (images.parquet must keep one per episode)
        return "rewritten in row groups" in mutation and "images.parquet" not in mutation
    return any(v in mutation for v in VALID[target])


# ---- one case ----------------------------------------------------------------------------------------------------------
def _files(root: Path, suffixes: tuple[str, ...] = ()) -> list[Path]:
    return sorted(p for p in root.rglob("*") if p.is_file() and not p.is_symlink() and (not suffixes or p.suffix in suffixes))


def _structured(path: Path, kind: str, ch) -> str:
    op = {"dtype": "dtype", "drop_column": "drop", "extra_column": "extra", "nonfinite": "nonfinite"}[kind]
    if path.suffix == ".parquet":
        return edit_parquet_file(path, op, ch)
    if path.suffix == ".jsonl":
        return edit_jsonl_file(path, op, ch)
    return edit_json_file(path, op, ch)


EPISODE_COLUMNS = ["episode_index", "length", "tasks", "from_timestamp", "to_timestamp", "chunk_index", "file_index",
                   "dataset_from_index", "dataset_to_index"]
INDEX_COLUMNS = ["episode_index", "frame_index", "index", "timestamp", "task_index"]


def mutate_dataset(root: Path, kind: str, ch) -> str:
    meta = root / "meta"
    if kind in ("truncate", "bitflip"):
        files = _files(root)
        if not files:
            return "no files"
        f = ch.choice(files)
        return f"{f.relative_to(root)}: " + (truncate if kind == "truncate" else bitflip)(f, ch)
    if kind in ("dtype", "drop_column", "extra_column", "nonfinite"):
        files = _files(root, (".parquet", ".json", ".jsonl"))
        f = ch.choice(files)
        return f"{f.relative_to(root)}: " + _structured(f, kind, ch)
    if kind == "info":
        return "meta/info.json: " + edit_info_file(meta / "info.json", ch)
    if kind == "episodes":
        tables = _files(meta / "episodes", (".parquet",)) + [p for p in _files(meta) if p.parent == meta and p.suffix in
                                                              (".jsonl", ".parquet")]
        if not tables:
            return "no episode tables"
        f = ch.choice(tables)
        op = ch.choice(["episodes", "rows"])
        if f.suffix == ".jsonl":
            return f"{f.relative_to(root)}: " + edit_jsonl_file(f, op, ch)
        import pyarrow.parquet as pq

        try:
            names = pq.read_schema(f).names
        except Exception:  # noqa: BLE001
            names = []
        cols = [c for c in names if c.split("/")[-1] in EPISODE_COLUMNS or c in ("task_index", "task", "__index_level_0__")]
        return f"{f.relative_to(root)}: " + edit_parquet_file(f, op, ch, cols or None)
    if kind == "rows":
        files = _files(root / "data", (".parquet",))
        if not files:
            return "no data files"
        if ch.int(0, 5) == 0:
            return split_data_file(root, ch)
        f = ch.choice(files)
        return f"{f.relative_to(root)}: " + edit_parquet_file(f, ch.choice(["rows", "episodes"]), ch, INDEX_COLUMNS)
    # paths
    how = ch.choice(["template", "symlink_out", "symlink_inside", "video_key", "break"])
    if how == "break":
        return break_file(root, ch)
    if how == "template":
        return "info.json: " + poison_template(meta / "info.json", ch) if (meta / "info.json").is_file() else "no info"
    if how == "video_key":
        try:
            return poison_video_key(root, ch)
        except Exception:  # noqa: BLE001 - info.json damaged by an earlier mutation
            return "info unreadable already"
    return (symlink_out if how == "symlink_out" else symlink_inside)(root, ch)


STORE_FILES = ("frames.parquet", "episodes.parquet", "images.parquet", "manifest.json")


def mutate_store(store: Path, kind: str, ch) -> str:
    present = [store / n for n in STORE_FILES if (store / n).is_file()]
    if kind in ("truncate", "bitflip"):
        f = ch.choice(present)
        return f"{f.name}: " + (truncate if kind == "truncate" else bitflip)(f, ch)
    if kind in ("dtype", "drop_column", "extra_column", "nonfinite"):
        f = ch.choice(present)
        return f"{f.name}: " + _structured(f, kind, ch)
    if kind == "manifest":
        return "manifest.json: " + edit_manifest(store / "manifest.json", ch)
    if kind == "episodes":
        return "episodes.parquet: " + edit_parquet_file(store / "episodes.parquet", ch.choice(["episodes", "rows"]), ch)
    if kind == "rows":
        f = ch.choice([p for p in present if p.suffix == ".parquet" and p.name != "episodes.parquet"])
        return f"{f.name}: " + edit_parquet_file(f, ch.choice(["rows", "episodes"]), ch)
    return poison_store_paths(store, ch) if ch.int(0, 2) else break_file(store, ch)


class Fuzzer:
    """Pristine copies of the fixtures and a store ingested from each, under ``work``; :meth:`case` runs one case."""

    def __init__(self, fixtures: Path, work: Path):
        self.work = Path(work)
        self.base = self.work / "base"
        for name, folder in FIXTURES.items():
            shutil.copytree(Path(fixtures) / folder, self.base / name / "src")
            ingest(self.base / name / "src", self.base / name / "store")
        # what a pristine store reads back as; the first read also pays the video decoder's imports, not a case
        self.expected = {name: read_back(self.base / name / "store") for name in FIXTURES}

    def case(self, ch, timeout: float = 10.0, target: str | None = None, fixture: str | None = None) -> dict:
        target = target or ch.choice(sorted(KINDS))
        fixture = fixture or ch.choice(sorted(FIXTURES))
        kinds = [ch.choice(KINDS[target]) for _ in range(ch.choice([1, 1, 1, 1, 2, 2, 3]))]
        d = self.work / "case"
        if d.exists() or d.is_symlink():
            shutil.rmtree(d)
        d.mkdir()
        rec = {"target": target, "fixture": fixture, "kinds": kinds, "mutations": [], "stage": None}
        t0 = time.perf_counter()
        try:
            with time_limit(timeout):
                rec["outcome"] = self._run(d, target, fixture, kinds, ch, rec)
        except Hang:
            rec["outcome"] = "hang"
        got = rec.pop("read", None)
        rec["valid"] = all(keeps_valid(target, m) for m in rec["mutations"])
        if rec["outcome"] in PASS and rec["valid"]:
            if rec["outcome"] != "clean":
                rec["outcome"], rec["error"] = "wrong", f"a valid rewrite was refused: {rec['error']}"
            elif not same(got, self.expected[fixture]):
                rec["outcome"], rec["error"] = "wrong", "a valid rewrite read back different from the pristine store"
        rec["seconds"] = round(time.perf_counter() - t0, 4)
        shutil.rmtree(d, ignore_errors=True)
        return rec

    def _run(self, d: Path, target: str, fixture: str, kinds: list[str], ch, rec: dict) -> str:
        if target == "dataset":
            root = d / "src"
            shutil.copytree(self.base / fixture / "src", root)
            rec["mutations"] = [f"{k}: {_mutation(mutate_dataset, root, k, ch)}" for k in kinds]
            (d / "out").mkdir()
            out = d / "out" / "store"
            rec["stage"] = "ingest"
            outcome = _attempt(lambda: ingest(root, out), rec)
            left = sorted(p.name for p in (d / "out").iterdir())
            if outcome == "refused" and left:
                rec["error"] = f"left at --out's folder after the refusal: {left}"
                return "partial"
            if outcome != "clean":
                return outcome
            if left != ["store"]:
                rec["error"] = f"beside the published store: {left}"
                return "partial"
        else:
            out = d / "store"
            shutil.copytree(self.base / fixture / "store", out)
            rec["mutations"] = [f"{k}: {_mutation(mutate_store, out, k, ch)}" for k in kinds]
        rec["stage"] = "read"
        return _attempt(lambda: rec.__setitem__("read", read_back(out)), rec)


def _mutation(fn, path: Path, kind: str, ch) -> str:
    """One mutation; one that cannot apply to what earlier ones left (a file already garbled) is skipped, named."""
    try:
        with np.errstate(all="ignore"):
            return fn(path, kind, ch)
    except Exception as e:  # noqa: BLE001 - the mutators' own limits, never the readers'
        return f"skipped ({type(e).__name__})"


def _attempt(fn, rec: dict) -> str:
    try:
        fn()
    except EqrlFault as e:
        rec["error"] = str(e)
        return "fault"
    except EqrlError as e:
        rec["error"] = str(e)
        if not e.where.strip() or not e.what.strip() or len(str(e)) > MAX_MESSAGE:
            return "bad_message"
        return "refused"
    except AssertionError as e:
        rec["error"] = f"AssertionError: {str(e)[:300]}"
        rec["where"] = _origin(e)
        return "inconsistent"
    except (Hang, KeyboardInterrupt, SystemExit):
        raise
    except BaseException as e:  # noqa: BLE001 - the point: anything else (a Rust panic too) is a failure to report
        rec["error"] = f"{type(e).__name__}: {str(e).splitlines()[0][:300] if str(e) else ''}"
        rec["where"] = _origin(e)
        return "traceback"
    return "clean"


def _origin(e: BaseException) -> str:
    """The innermost frame of our code (eqrl_offline or tests) the exception went through, and the innermost of all."""
    frames = traceback.extract_tb(e.__traceback__)
    ours = [f for f in frames if "eqrl_offline" in f.filename]
    last = frames[-1] if frames else None
    pick = ours[-1] if ours else last
    where = f"{Path(pick.filename).name}:{pick.lineno} {pick.name}" if pick else "?"
    if last and pick is not last:
        where += f" (raised in {Path(last.filename).name}:{last.lineno})"
    return where
