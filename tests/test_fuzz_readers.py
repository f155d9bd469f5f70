"""The reader fuzz (tests/fuzz_readers.py), bounded for ``make test``: hypothesis draws the mutations of a copy of
each real fixture (ingested through ``eqrl ingest``'s library call into a fresh --out) and of a store ingested from it
(read back through ``Store``); every case ends clean or refused in one line, nothing left at --out. The big run is
scripts/fuzz_readers.py (reports/fuzz.md). Below it, one deterministic case per bug the fuzz found."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from fuzz_mutations import HypothesisChooser
from fuzz_readers import FAIL, PASS, Fuzzer
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from eqrl_cli.main import app
from eqrl_offline.data import ingest, open_store
from eqrl_offline.errors import EqrlError, EqrlFault

EXAMPLES = 100  # per (target, fixture): 400 cases, ~15 s here


@pytest.fixture(scope="module")
def fuzzer(tmp_path_factory, shared_fixtures) -> Fuzzer:
    return Fuzzer(shared_fixtures, tmp_path_factory.mktemp("fuzz"))


@pytest.mark.parametrize("target", ["dataset", "store"])
@pytest.mark.parametrize("fixture", ["v30", "v21"])
@settings(max_examples=EXAMPLES, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(data=st.data())
def test_every_mutation_ends_clean_or_refused(fuzzer, target, fixture, data):
    r = fuzzer.case(HypothesisChooser(data), timeout=20, target=target, fixture=fixture)
    assert r["outcome"] in PASS, r


def test_the_harness_sees_each_failure(fuzzer, monkeypatch):
    """The checks can fail: a reader that raises something else is a traceback, one that leaves its temporary is
    partial, one that loops is a hang, one that reads back a store out of step with its manifest is inconsistent."""
    import time

    import fuzz_readers

    class Once:  # the smallest chooser: always the first option
        def int(self, lo, hi):
            return lo

        def choice(self, seq):
            return list(seq)[0]

    def boom(*a, **k):
        raise KeyError("x")

    def leave_tmp(root, out, **k):
        (out.parent / f".{out.name}.tmp-1").mkdir()
        raise EqrlError(root, "refused")

    def loop(*a, **k):
        while True:
            time.sleep(0.01)

    def shapeless(path):
        raise AssertionError("states (3, 0)")

    for fn, outcome in ((boom, "traceback"), (leave_tmp, "partial"), (loop, "hang")):
        monkeypatch.setattr(fuzz_readers, "ingest", fn)
        assert fuzzer.case(Once(), timeout=1, target="dataset", fixture="v21")["outcome"] == outcome
    monkeypatch.setattr(fuzz_readers, "read_back", shapeless)
    assert fuzzer.case(Once(), timeout=5, target="store", fixture="v21")["outcome"] == "inconsistent"
    assert set(FAIL) >= {"traceback", "partial", "hang", "inconsistent", "wrong"}


# ---- one case per bug the fuzz found: each was a traceback, an accepted bad input, or a wrong exit code -------------
def _info(root, fn):
    _json(root / "meta" / "info.json", fn)


def _json(path, fn):
    d = json.loads(path.read_text())
    fn(d)
    path.write_text(json.dumps(d))  # NaN as the bare token NaN, as Python writes it


def _jsonl(path, i, fn):
    rows = [json.loads(x) for x in path.read_text().splitlines()]
    fn(rows[i])
    path.write_text("".join(json.dumps(r) + "\n" for r in rows))


def _parquet(path, fn):
    pq.write_table(fn(pq.read_table(path)), path)


def _set(t, name, arr):
    return t.set_column(t.column_names.index(name), name, arr)


EP30 = "meta/episodes/chunk-000/file-000.parquet"
DATA30 = "data/chunk-000/file-000.parquet"
DATA21 = "data/chunk-000/episode_000001.parquet"

DATASET_BUGS = {
    # was: TypeError in check_episodes (int() of a list)
    "episode_index_a_list": ("v21", lambda r: _jsonl(r / "meta/episodes.jsonl", 2, lambda x: x.update(episode_index=[2, 2])),
                             ("episodes.jsonl", "line 3", "'episode_index'", "whole number")),
    # was: ValueError in check_episodes (int('/etc/passwd'))
    "length_a_string": ("v21", lambda r: _jsonl(r / "meta/episodes.jsonl", 1, lambda x: x.update(length="13")),
                        ("episodes.jsonl", "'length'", "whole number")),
    # was: TypeError, unhashable list, in read_tasks
    "task_index_a_list": ("v21", lambda r: _jsonl(r / "meta/tasks.jsonl", 0, lambda x: x.update(task_index=[0])),
                          ("tasks.jsonl", "'task_index'")),
    # was: polars SchemaError in episodes_table
    "task_not_a_string": ("v21", lambda r: _jsonl(r / "meta/tasks.jsonl", 0, lambda x: x.update(task=["a", "b"])),
                          ("tasks.jsonl", "'task'", "str")),
    # was: accepted, then ValueError in Store.tasks_of (int('False')) on every later command
    "task_index_bools": ("v30", lambda r: _parquet(r / "meta/tasks.parquet",
                                                    lambda t: _set(t, "task_index", pa.array([False, True]))),
                         ("tasks.parquet", "'task_index'", "integers")),
    "task_listed_twice": ("v30", lambda r: _parquet(r / "meta/tasks.parquet", lambda t: _set(t, "task_index", pa.array([0, 0]))),
                          ("tasks.parquet", "task index 0", "twice")),
    # was: UnicodeDecodeError
    "jsonl_not_utf8": ("v21", lambda r: (r / "meta/episodes.jsonl").write_bytes(b'{"episode_index": 0, "length": 8}\n\xff\xfe'),
                       ("episodes.jsonl", "not UTF-8")),
    # was: TypeError in aggregate_episode_stats
    "episode_stats_an_int": ("v21", lambda r: _jsonl(r / "meta/episodes_stats.jsonl", 0,
                                                      lambda x: x["stats"].update(action=7)),
                             ("episodes_stats.jsonl", "line 1", "'action'")),
    "episode_stats_wrong_size": ("v21", lambda r: _jsonl(r / "meta/episodes_stats.jsonl", 1,
                                                          lambda x: x["stats"]["action"].update(mean=[0.0] * 6)),
                                 ("episodes_stats.jsonl", "line 2", "6 values", "expected 7")),
    "stats_nan": ("v30", lambda r: _json(r / "meta/stats.json", lambda d: d["action"]["std"].__setitem__(2, float("nan"))),
                  ("stats.json", "'action' std", "finite")),
    # was: KeyError, a field twice in the schema
    "index_column_declared_image": ("v30", lambda r: _info(r, lambda d: d["features"]["episode_index"].update(dtype="image")),
                                    ("info.json", "'episode_index'", "index, state or action")),
    # was: accepted (a store with fps 0, or NaN)
    "fps_zero": ("v30", lambda r: _info(r, lambda d: d.update(fps=0)), ("info.json", "'fps'", "> 0")),
    "fps_missing": ("v21", lambda r: _info(r, lambda d: d.pop("fps")), ("info.json", "'fps'", "> 0")),
    # was: TypeError (unhashable dtype) in vector_feature
    "dtype_a_list": ("v30", lambda r: _info(r, lambda d: d["features"]["action"].update(dtype=["float32"])),
                     ("info.json", "'action'", "dtype")),
    # was: RecursionError in the JSON parser
    "info_nested_too_deep": ("v30", lambda r: (r / "meta/info.json").write_text(
        (r / "meta/info.json").read_text()[:-1] + ', "x": ' + "[" * 100000 + "]" * 100000 + "}"),
                             ("info.json", "nested too deeply")),
    # was: accepted, then MemoryError (140 GiB) when the frames were read
    "image_shape_huge": ("v21", lambda r: _info(r, lambda d: d["features"]["observation.images.wrist"].update(
        shape=[100000, 100000, 3])), ("info.json", "at most 16384")),
    # was: accepted; the frames' timestamps then point nowhere
    "from_timestamp_nan": ("v30", lambda r: _parquet(r / EP30, lambda t: _set(
        t, "videos/observation.images.front/from_timestamp", pa.array([0.0, float("nan"), 1.45]))),
                           ("file-000.parquet", "from_timestamp", "finite")),
    # was: ArrowInvalid when casting strings to float
    "reward_strings": ("v21", lambda r: [_info(r, lambda d: d["features"].update({"next.reward": {"dtype": "float32", "shape": [1]}}))]
                       + [_parquet(f, lambda t: t.append_column("next.reward", pa.array(["x"] * t.num_rows)))
                          for f in sorted((r / "data").rglob("*.parquet"))],
                       ("'next.reward'", "one number per frame")),
    # was: ArrowInvalid, the data files' schemas not unifiable
    "files_disagree_on_a_type": ("v21", lambda r: [_info(r, lambda d: d["features"].update({"next.done": {"dtype": "bool", "shape": [1]}}))]
                                 + [_parquet(f, lambda t, i=i: t.append_column(
                                     "next.done", pa.array([True] * t.num_rows) if i else pa.array([1.0] * t.num_rows)))
                                    for i, f in enumerate(sorted((r / "data").rglob("*.parquet")))],
                                 ("data", "disagree", "type")),
    # was: a column in some data files only, read as nulls in the others
    "column_in_one_file_only": ("v21", lambda r: [_info(r, lambda d: d["features"].update({"next.reward": {"dtype": "float32", "shape": [1]}})),
                                                  _parquet(r / DATA21, lambda t: t.append_column("next.reward", pa.array([1.0] * t.num_rows)))],
                                ("'next.reward'", "every data file")),
    # was: ValueError (int() of NaN): a list column with null rows, checked for its width first
    "state_null_rows": ("v30", lambda r: _parquet(r / DATA30, lambda t: _set(
        t, "observation.state", pa.array([None] + t.column("observation.state").to_pylist()[1:], pa.list_(pa.float32())))),
                        ("file-000.parquet", "'observation.state'", "null rows")),
}


@pytest.mark.parametrize("case", sorted(DATASET_BUGS))
def test_dataset_bug_is_one_line(request, tmp_path, case):
    fixture, mutate, needles = DATASET_BUGS[case]
    root = request.getfixturevalue(fixture)
    mutate(root)
    r = CliRunner().invoke(app, ["ingest", str(root), "--out", str(tmp_path / "out")])
    assert r.exit_code == 2, r.output
    lines = [x for x in r.output.strip().splitlines() if x.strip()]
    assert len(lines) == 1, r.output
    for n in needles:
        assert n in lines[0], lines[0]
    assert not (tmp_path / "out").exists() and not list(tmp_path.glob(".out.*"))


def test_a_broken_link_is_bad_input_not_a_fault(v30, tmp_path):
    """A listed file that is a dangling symlink is the dataset's fault (exit 2), not the environment's (exit 3)."""
    (v30 / EP30).unlink()
    (v30 / EP30).symlink_to("gone.parquet")
    with pytest.raises(EqrlError) as e:
        ingest(v30, tmp_path / "out")
    assert not isinstance(e.value, EqrlFault) and "broken symlink" in str(e.value)


# ---- the store reader ---------------------------------------------------------------------------------------------------
def _manifest(store, fn):
    p = store / "manifest.json"
    d = json.loads(p.read_text())
    fn(d)
    p.write_text(json.dumps(d))


STORE_BUGS = {
    # was: KeyError / TypeError in Store.fps; ValueError in Store.stats; AttributeError in tasks_of; TypeError in Path()
    "fps_missing": (lambda s: _manifest(s, lambda m: m.pop("fps")), ("manifest.json", "'fps'")),
    "fps_a_list": (lambda s: _manifest(s, lambda m: m.update(fps=[20])), ("manifest.json", "'fps'")),
    "stats_count_a_string": (lambda s: _manifest(s, lambda m: m["stats"]["action"].update(count="x")),
                             ("manifest.json", "stats.action.count")),
    "stats_nan": (lambda s: _manifest(s, lambda m: m["stats"]["action"].update(std=[float("nan")] * 7)),
                  ("manifest.json", "stats.action.std", "finite")),
    "tasks_a_string": (lambda s: _manifest(s, lambda m: m.update(tasks="t")), ("manifest.json", "'tasks'")),
    "source_a_list": (lambda s: _manifest(s, lambda m: m.update(source=["x"])), ("manifest.json", "'source'")),
    "shape_not_the_data": (lambda s: _manifest(s, lambda m: [m["features"]["observation.state"].update(shape=[8]),
                                                             m["obs_parts"][0].__setitem__(1, 8)]
                                               + [v.append(0.0) for k, v in m["stats"]["observation.state"].items() if k != "count"]),
                           ("frames.parquet", "'observation.state'", "8 floats")),
    "manifest_not_utf8": (lambda s: (s / "manifest.json").write_bytes(b'{"format": 1, "x": "\xff"}'),
                          ("manifest.json", "not valid JSON")),
    # was: AttributeError (flatten) in Store._matrix; all-null rows read back as a (31, 0) array
    "state_strings": (lambda s: _parquet(s / "frames.parquet", lambda t: _set(t, "observation.state", pa.array(["x"] * t.num_rows))),
                      ("frames.parquet", "'observation.state'")),
    "state_null_rows": (lambda s: _parquet(s / "frames.parquet", lambda t: _set(
        t, "observation.state", pa.nulls(t.num_rows, t.schema.field("observation.state").type))),
                        ("frames.parquet", "null rows")),
    # was: polars DuplicateError
    "column_twice": (lambda s: _parquet(s / "frames.parquet", lambda t: t.append_column("task_index", t.column("task_index"))),
                     ("frames.parquet", "'task_index'", "2 times")),
    # was: ValueError (int() of NaN) in tasks_of
    "task_index_nulls": (lambda s: _parquet(s / "frames.parquet", lambda t: _set(t, "task_index", pa.nulls(t.num_rows, pa.int64()))),
                         ("frames.parquet", "'task_index'", "null rows")),
    # was: read back silently, the rows no longer matching the episode table
    "episode_ranges_off": (lambda s: _parquet(s / "episodes.parquet", lambda t: _set(
        t, "to_row", pa.array(np.r_[t.column("to_row").to_numpy()[:-1], 99]))), ("episodes.parquet", "tile")),
    "frames_reordered": (lambda s: _parquet(s / "frames.parquet", lambda t: t.take(list(range(t.num_rows - 1, -1, -1)))),
                         ("frames.parquet", "row 0", "episode table")),
    # was: IndexError in FrameReader.read (float row bounds)
    "row_bounds_floats": (lambda s: _parquet(s / "episodes.parquet", lambda t: _set(
        t, "from_row", t.column("from_row").cast(pa.float64()))), ("episodes.parquet", "'from_row'", "integers")),
    # was: a bit flip in a data page read back as other numbers (now every page carries a CRC)
    "bit_flip_in_a_page": (lambda s: _flip(s / "frames.parquet", 300), ("frames.parquet", "corrupt")),
    # was: MemoryError allocating the declared frame size before any frame decoded
    "media_shape_huge": (lambda s: _manifest(s, lambda m: m["media"]["observation.images.wrist"].update(shape=[3, 100000, 100000])),
                         ("manifest.json", "at most 16384")),
}


def _flip(path, at):
    b = bytearray(path.read_bytes())
    b[at] ^= 0x10
    path.write_bytes(bytes(b))


@pytest.mark.parametrize("case", sorted(STORE_BUGS))
def test_store_bug_is_one_refusal(v21, tmp_path, case):
    store = tmp_path / "store"
    ingest(v21, store)
    mutate, needles = STORE_BUGS[case]
    mutate(store)
    with pytest.raises(EqrlError) as e:
        s = open_store(store)
        s.states(), s.actions(), s.frames, s.tasks_of(np.arange(31)), s.frames_of("observation.images.wrist", np.arange(31))
    for n in needles:
        assert n in str(e.value), str(e.value)
    assert "\n" not in str(e.value) and len(str(e.value)) < 600


@pytest.mark.parametrize("what", ["@file a number", "@ts a string"])
def test_frame_locations_of_another_type_are_refused(v30, tmp_path, what):
    """Was: TypeError (PosixPath / float) and unhashable list while decoding."""
    store = tmp_path / "store"
    ingest(v30, store)
    f, col = store / "images.parquet", "observation.images.front" + what.split()[0]
    pf = pq.ParquetFile(f)
    t = pf.read()
    t = _set(t, col, pa.array([1.5] * t.num_rows) if "@file" in col else pa.array(["x"] * t.num_rows))
    with pq.ParquetWriter(f, t.schema) as w:
        at = 0
        for g in range(pf.metadata.num_row_groups):
            n = pf.metadata.row_group(g).num_rows
            w.write_table(t.slice(at, n))
            at += n
    with pytest.raises(EqrlError, match=f"{col}' has type"):
        open_store(store).frames_of("observation.images.front", np.arange(38))


def test_an_old_store_without_page_checksums_still_reads(v21, tmp_path):
    store = tmp_path / "store"
    ingest(v21, store)
    for name in ("frames.parquet", "episodes.parquet"):
        pq.write_table(pq.read_table(store / name), store / name)  # no CRCs, as ingest wrote before
    assert open_store(store).states().shape == (31, 7)
    shutil.rmtree(store)


@pytest.mark.parametrize("name", ["episodes.parquet", "frames.parquet"])
def test_schema_metadata_that_is_not_utf8_is_ignored(v21, tmp_path, name):
    """Was: a Rust panic in polars (``PanicException``, past every ``except Exception``: the big run's one crash) on a
    bit flip in the Arrow schema metadata. Nothing reads that metadata, so the store reads as before."""
    store = tmp_path / "store"
    ingest(v21, store)
    before = open_store(store)
    want = (before.episodes, before.frames)
    t = pq.read_table(store / name)
    pq.write_table(t.replace_schema_metadata({b"ARROW:schemc": b"\xd9\xff garbage"}), store / name)
    s = open_store(store)
    assert s.episodes.equals(want[0]) and s.frames.equals(want[1])
