"""Bad input through the real CLI: exit code 2, one line naming the file and the problem, nothing written."""

from __future__ import annotations

import json

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from eqrl_cli.main import app


def run_ingest(src, out, *extra):
    return CliRunner().invoke(app, ["ingest", str(src), "--out", str(out), *extra])


def assert_one_line_error(r, *needles):
    assert r.exit_code == 2, r.output
    lines = [ln for ln in r.output.strip().splitlines() if ln.strip()]
    assert len(lines) == 1, r.output
    for n in needles:
        assert n in lines[0], lines[0]


def _edit_info(root, fn):
    p = root / "meta" / "info.json"
    info = json.loads(p.read_text())
    fn(info)
    p.write_text(json.dumps(info))


def _rewrite_actions(path, fn):
    t = pq.read_table(path)
    col = t.column("action").combine_chunks()
    vals = np.asarray(col.flatten()).reshape(len(col), -1).copy()
    vals = fn(vals)
    arr = pa.FixedSizeListArray.from_arrays(pa.array(vals.reshape(-1).astype(np.float32)), vals.shape[1])
    pq.write_table(t.set_column(t.column_names.index("action"), "action", arr), path)


def test_path_does_not_exist(tmp_path):
    r = run_ingest(tmp_path / "nope", tmp_path / "out")
    assert_one_line_error(r, "nope", "no such file")
    assert not (tmp_path / "out").exists()


def test_not_a_lerobot_dataset(tmp_path):
    (tmp_path / "folder").mkdir()
    r = run_ingest(tmp_path / "folder", tmp_path / "out")
    assert_one_line_error(r, "folder", "meta/info.json")


def test_unsupported_version(v30, tmp_path):
    _edit_info(v30, lambda i: i.update(codebase_version="v1.6"))
    r = run_ingest(v30, tmp_path / "out")
    assert_one_line_error(r, "info.json", "v1.6", "not supported")


def test_missing_action_key(v30, tmp_path):
    r = run_ingest(v30, tmp_path / "out", "--action-key", "action.joints")
    assert_one_line_error(r, "info.json", "action.joints", "not found")


def test_wrong_shape(v30, tmp_path):
    _edit_info(v30, lambda i: i["features"]["action"].update(shape=[8]))
    r = run_ingest(v30, tmp_path / "out")
    assert_one_line_error(r, "file-000.parquet", "action", "[8]")


def test_nan_in_actions(v21, tmp_path):
    f = v21 / "data/chunk-000/episode_000001.parquet"

    def put_nan(v):
        v[3, 2] = np.nan
        return v

    _rewrite_actions(f, put_nan)
    r = run_ingest(v21, tmp_path / "out")
    assert_one_line_error(r, "episode_000001.parquet", "NaN", "row 3")


def test_truncated_parquet(v30, tmp_path):
    f = v30 / "data/chunk-000/file-000.parquet"
    f.write_bytes(f.read_bytes()[:200])
    r = run_ingest(v30, tmp_path / "out")
    assert_one_line_error(r, "file-000.parquet", "corrupt or truncated")


def test_empty_dataset(v30, tmp_path):
    (v30 / "data/chunk-000/file-000.parquet").unlink()
    r = run_ingest(v30, tmp_path / "out")
    assert_one_line_error(r, "data", "empty")


def test_length_mismatch_with_metadata(v21, tmp_path):
    p = v21 / "meta/episodes.jsonl"
    p.write_text(p.read_text().replace('"length": 13', '"length": 14'))
    r = run_ingest(v21, tmp_path / "out")
    assert_one_line_error(r, "episodes.jsonl", "episode 1", "14")


def test_non_contiguous_frames(v21, tmp_path):
    f = v21 / "data/chunk-000/episode_000000.parquet"
    t = pq.read_table(f)
    pq.write_table(t.filter(pa.compute.not_equal(t.column("frame_index"), 4)), f)
    r = run_ingest(v21, tmp_path / "out")
    assert_one_line_error(r, "episode 0", "frame_index")


@pytest.mark.parametrize("force", [False, True])
def test_existing_out(v30, v21, tmp_path, force):
    out = tmp_path / "out"
    assert run_ingest(v30, out).exit_code == 0
    before = (out / "manifest.json").read_text()
    if force:
        r = run_ingest(v21, out, "--force")
        assert r.exit_code == 0, r.output
        assert json.loads((out / "manifest.json").read_text())["codebase_version"] == "v2.1"
    else:
        r = run_ingest(v21, out)
        assert_one_line_error(r, "out", "already exists", "--force")
        assert (out / "manifest.json").read_text() == before


def test_failed_ingest_keeps_old_store(v30, tmp_path):
    out = tmp_path / "out"
    assert run_ingest(v30, out).exit_code == 0
    before = (out / "manifest.json").read_text()
    f = v30 / "data/chunk-000/file-000.parquet"
    f.write_bytes(b"garbage")
    r = run_ingest(v30, out, "--force")
    assert r.exit_code == 2
    assert (out / "manifest.json").read_text() == before


def test_json_output(v30, tmp_path):
    r = run_ingest(v30, tmp_path / "out", "--json")
    assert r.exit_code == 0, r.output
    doc = json.loads(r.output)
    assert doc["episodes"] == 3 and doc["frames"] == 38 and doc["action_dim"] == 7
    assert len(doc["action_min"]) == 7 and doc["tasks"] == {"0": "task 0", "1": "task 1"}


# ---- corrupt or mistyped metadata and columns: one line, exit 2, never a traceback -----------------------------------
@pytest.mark.parametrize("case,needles", [
    ("tasks", ("tasks.parquet", "corrupt or truncated")),
    ("stats", ("stats.json", "not valid JSON")),
    ("fps", ("info.json", "'fps'")),
    ("features", ("info.json", "'features' is a list")),
    ("string_action", ("action", "expected numbers")),
    ("string_index", ("index column is not numeric",)),
    ("empty_episode", ("have metadata", "no frames")),
])
def test_corrupt_metadata_and_columns(v30, tmp_path, case, needles):
    if case == "tasks":
        (v30 / "meta" / "tasks.parquet").write_bytes(b"PAR1 broken")
    elif case == "stats":
        (v30 / "meta" / "stats.json").write_bytes(b"\xff\xfe{not utf-8")
    elif case == "fps":
        _edit_info(v30, lambda i: i.update(fps="twenty"))
    elif case == "features":
        _edit_info(v30, lambda i: i.update(features=list(i["features"])))
    else:
        data = v30 / "data" / "chunk-000" / "file-000.parquet"
        t = pq.read_table(data)
        if case == "string_action":
            col = t.column("action").combine_chunks()
            strs = pa.array([[str(v) for v in row] for row in col.to_pylist()], pa.list_(pa.string()))
            t = t.set_column(t.column_names.index("action"), "action", strs)
        elif case == "string_index":
            idx = t.column_names.index("frame_index")
            t = t.set_column(idx, "frame_index", pa.array(["f"] * t.num_rows))
        else:  # the last episode's frames removed, its metadata kept
            last = max(t.column("episode_index").to_pylist())
            t = t.filter(pa.compute.not_equal(t.column("episode_index"), last))
        pq.write_table(t, data)
    r = run_ingest(v30, tmp_path / "out")
    assert_one_line_error(r, *needles)
    assert not (tmp_path / "out").exists()
