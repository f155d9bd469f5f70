"""A dataset's paths resolve inside its root (issue 34): info.json's path templates are checked before use (known fields
only, no attribute or index access, no conversion, no format spec but zero-padding, relative, no ``..``), and every
file a reader opens resolves inside the root (a symlink out is refused, one inside is fine).

Every vector poisons a copy of a real fixture so that, without the check, ingest would succeed by reading or naming a
*canary* outside the root (a valid copy of the file it stands for). The refusal is asserted through the CLI (exit 2,
one line naming the file and what was expected), and so is its effect: no store published, the canary never read
(its access time is set before its modification time, so any read moves it under relatime or strictatime).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from eqrl_cli.main import app
from eqrl_offline.data import ingest, open_store
from eqrl_offline.errors import EqrlError

VIDEO = "videos/observation.images.front/chunk-000/file-000.mp4"
KEY = "observation.images.front"
REAL_VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"


def run_ingest(src: Path, out: Path):
    return CliRunner().invoke(app, ["ingest", str(src), "--out", str(out)])


def assert_refused(r, out: Path, *needles: str) -> str:
    assert r.exit_code == 2, r.output
    lines = [ln for ln in r.output.strip().splitlines() if ln.strip()]
    assert len(lines) == 1, r.output
    for n in needles:
        assert n in lines[0], lines[0]
    assert not out.exists() and not list(out.parent.glob(f".{out.name}.*")), "something was published"
    return lines[0]


class Canary:
    """Files outside the root that would be read if a check were missing; ``read()`` says whether any was."""

    def __init__(self):
        self.files: list[Path] = []

    def plant(self, path: Path, data: bytes) -> Path:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(data)
        self.watch(path)
        return path

    def watch(self, path: Path) -> None:
        for f in [path] if path.is_file() else sorted(p for p in path.rglob("*") if p.is_file()):
            st = f.stat()
            os.utime(f, (st.st_mtime - 3600, st.st_mtime))  # atime before mtime: the next read moves it
            self.files.append(f)

    def atimes(self) -> list[float]:
        return [f.stat().st_atime for f in self.files]


@pytest.fixture
def canary(tmp_path) -> Canary:
    c = Canary()
    probe = c.plant(tmp_path / "probe", b"x")
    before = probe.stat().st_atime
    probe.read_bytes()
    if probe.stat().st_atime == before:
        pytest.skip("this file system does not record reads (noatime); the canaries could not tell")
    c.files.clear()
    return c


def edit_info(root: Path, **fields) -> None:
    p = root / "meta" / "info.json"
    info = json.loads(p.read_text())
    info.update(fields)
    p.write_text(json.dumps(info))


def move_out(root: Path, rel: str, outside: Path, canary: Canary, relative: bool = False) -> Path:
    """``root/rel`` moved to ``outside/rel`` (watched) and linked back, by an absolute or a relative link."""
    src, dst = root / rel, outside / rel
    dst.parent.mkdir(parents=True, exist_ok=True)
    shutil.move(src, dst)
    canary.watch(dst)
    src.symlink_to(os.path.relpath(dst, src.parent) if relative else dst, target_is_directory=dst.is_dir())
    return dst


# ---- templates ----------------------------------------------------------------------------------------------------------
def _video_template_case(v30: Path, tmp: Path, canary: Canary, case: str) -> tuple[str, ...]:
    """Poison video_path; plant a valid video where the poisoned template leads; return what the refusal names."""
    real = (v30 / VIDEO).read_bytes()
    tail = "chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
    if case == "dotdot":
        edit_info(v30, video_path="../outside/videos/{video_key}/" + tail)
        canary.plant(tmp / "outside" / VIDEO, real)
        return ("video_path", "'..'")
    if case == "absolute":
        edit_info(v30, video_path=str(tmp / "outside") + "/videos/{video_key}/" + tail)
        canary.plant(tmp / "outside" / VIDEO, real)
        return ("video_path", "absolute")
    if case == "attribute":
        edit_info(v30, video_path="videos/{video_key.__class__.__name__}/" + tail)
        (v30 / "videos/str/chunk-000").mkdir(parents=True)
        shutil.copy(v30 / VIDEO, v30 / "videos/str/chunk-000/file-000.mp4")
        return ("video_path", "attribute or index")
    if case == "index":
        edit_info(v30, video_path="videos/{video_key[0]}/" + tail)
        (v30 / "videos/o/chunk-000").mkdir(parents=True)
        shutil.copy(v30 / VIDEO, v30 / "videos/o/chunk-000/file-000.mp4")
        return ("video_path", "attribute or index")
    if case == "conversion":
        edit_info(v30, video_path="videos/{video_key!s}/" + tail)  # formats to the real path: only the check refuses
        return ("video_path", "conversion")
    if case == "format_spec":
        edit_info(v30, video_path="videos/{video_key}/chunk-{chunk_index:>8}/file-{file_index:03d}.mp4")
        (v30 / "videos" / KEY / ("chunk-" + " " * 7 + "0")).mkdir()
        shutil.copy(v30 / VIDEO, v30 / "videos" / KEY / ("chunk-" + " " * 7 + "0") / "file-000.mp4")
        return ("video_path", "format spec")
    if case == "unknown_field":  # v2.1's field in a v3.0 template: str.format raised KeyError, a traceback
        edit_info(v30, video_path="videos/{video_key}/episode_{episode_index:06d}.mp4")
        return ("video_path", "episode_index", "chunk_index")
    if case == "data_path_dotdot":  # data files are found by glob, but a poisoned template is refused all the same
        edit_info(v30, data_path="../outside/data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet")
        canary.plant(tmp / "outside/data/chunk-000/file-000.parquet", (v30 / "data/chunk-000/file-000.parquet").read_bytes())
        return ("data_path", "'..'")
    raise AssertionError(case)


@pytest.mark.parametrize("case", ["dotdot", "absolute", "attribute", "index", "conversion", "format_spec", "unknown_field",
                                  "data_path_dotdot"])
def test_poisoned_template_v30(v30, tmp_path, canary, case):
    needles = _video_template_case(v30, tmp_path, canary, case)
    before = canary.atimes()
    out = tmp_path / "out"
    assert_refused(run_ingest(v30, out), out, "info.json", *needles)
    assert canary.atimes() == before


@pytest.mark.parametrize("field,template,needles", [
    ("data_path", "data/chunk-{episode_chunk.real:03d}/episode_{episode_index:06d}.parquet", ("attribute or index",)),
    ("data_path", "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet", ("chunk_index", "episode_chunk")),
    ("video_path", "/etc/{video_key}/episode_{episode_index:06d}.mp4", ("absolute",)),  # unused (no video), still refused
    ("data_path", "data/{}/episode_{episode_index}.parquet", ("unnamed",)),
    ("data_path", "data/chunk-{episode_chunk:03d/episode.parquet", ("not a valid template",)),
    ("data_path", 7, ("a path template string",)),
])
def test_poisoned_template_v21(v21, tmp_path, field, template, needles):
    edit_info(v21, **{field: template})
    out = tmp_path / "out"
    assert_refused(run_ingest(v21, out), out, "info.json", field, *needles)


def test_video_key_walking_out(v30, tmp_path, canary):
    """A video feature whose key holds ``..``: the template is fine, the path it gives is not."""
    bad = "../../outside/k"
    info = json.loads((v30 / "meta/info.json").read_text())
    info["features"][bad] = info["features"].pop(KEY)
    (v30 / "meta/info.json").write_text(json.dumps(info))
    ep = v30 / "meta/episodes/chunk-000/file-000.parquet"
    t = pq.read_table(ep)
    pq.write_table(t.rename_columns([c.replace(f"videos/{KEY}/", f"videos/{bad}/") for c in t.column_names]), ep)
    canary.plant(tmp_path / "outside/k/chunk-000/file-000.mp4", (v30 / VIDEO).read_bytes())  # where it would lead
    assert (v30 / REAL_VIDEO_PATH.format(video_key=bad, chunk_index=0, file_index=0)).resolve().is_file()
    out = tmp_path / "out"
    assert_refused(run_ingest(v30, out), out, "info.json", "video_path", bad, "outside")


# ---- symlinks ------------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("fixture,rel,relative", [
    ("v30", "meta/info.json", False),
    ("v30", "data/chunk-000/file-000.parquet", False),
    ("v30", "meta/episodes/chunk-000/file-000.parquet", True),
    ("v30", "meta/tasks.parquet", False),
    ("v30", "meta/stats.json", True),
    ("v30", VIDEO, False),
    ("v21", "data/chunk-000", True),  # a folder on the way
    ("v21", "data/chunk-000/episode_000001.parquet", False),
    ("v21", "meta/episodes.jsonl", True),
    ("v21", "meta/tasks.jsonl", False),
    ("v21", "meta/episodes_stats.jsonl", False),
    ("v21", "meta", True),
])
def test_symlink_out_of_the_root(request, tmp_path, canary, fixture, rel, relative):
    root = request.getfixturevalue(fixture)
    move_out(root, rel, tmp_path / "outside", canary, relative)
    before = canary.atimes()
    out = tmp_path / "out"
    line = assert_refused(run_ingest(root, out), out, "outside the dataset root", str(root.resolve()))
    assert Path(rel).name in line or Path(rel).parts[0] in line, line
    assert canary.atimes() == before, "a file outside the root was read"


def test_symlinks_inside_the_root_are_fine(v30, tmp_path):
    """A link to a file elsewhere inside the root, and a root that is itself a link, ingest as before."""
    data = v30 / "data/chunk-000/file-000.parquet"
    (v30 / "blobs").mkdir()
    shutil.move(data, v30 / "blobs/data.parquet")
    data.symlink_to("../../blobs/data.parquet")
    link = tmp_path / "link-to-root"
    link.symlink_to(v30)
    r = CliRunner().invoke(app, ["ingest", str(link), "--out", str(tmp_path / "out")])
    assert r.exit_code == 0, r.output
    assert open_store(tmp_path / "out").states().shape == (38, 7)


def test_refusal_through_the_installed_cli(v21, tmp_path, canary):
    """The same refusal from the real ``eqrl`` command in a fresh process: exit 2, one line on stderr, none on stdout."""
    move_out(v21, "data/chunk-000/episode_000000.parquet", tmp_path / "outside", canary)
    before = canary.atimes()
    eqrl = Path(sys.executable).with_name("eqrl")
    r = subprocess.run([str(eqrl), "ingest", str(v21), "--out", str(tmp_path / "out")], capture_output=True, text=True,
                       timeout=120, env={**os.environ, "COLUMNS": "300"})
    assert r.returncode == 2, r.stderr
    assert r.stdout == "" and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert "episode_000000.parquet" in r.stderr and "outside the dataset root" in r.stderr
    assert not (tmp_path / "out").exists() and canary.atimes() == before


# ---- a store's frame locations: the frames are read from the source root, and only from there ------------------------
def _point_store_at(store: Path, rel: str, size: int) -> None:
    refs = store / "images.parquet"
    pf = pq.ParquetFile(refs)
    t = pf.read()
    col = f"{KEY}@file"
    t = t.set_column(t.column_names.index(col), col, pa.array([rel] * t.num_rows, pa.string()))
    with pq.ParquetWriter(refs, t.schema) as w:  # the row groups (one per episode) as ingest wrote them
        at = 0
        for g in range(pf.metadata.num_row_groups):
            n = pf.metadata.row_group(g).num_rows
            w.write_table(t.slice(at, n))
            at += n
    m = json.loads((store / "manifest.json").read_text())
    m["media"][KEY]["files"] = {rel: size}
    (store / "manifest.json").write_text(json.dumps(m))


@pytest.mark.parametrize("how", ["dotdot", "absolute", "symlink"])
def test_store_frames_stay_in_the_source(v30, tmp_path, canary, how):
    store = tmp_path / "store"
    ingest(v30, store)
    real = (v30 / VIDEO).read_bytes()
    if how == "symlink":  # the source's video replaced by a link out after ingest
        move_out(v30, VIDEO, tmp_path / "outside", canary)
    else:
        target = canary.plant(tmp_path / "outside.mp4", real)
        _point_store_at(store, "../outside.mp4" if how == "dotdot" else str(target), len(real))
    before = canary.atimes()
    with pytest.raises(EqrlError) as e:
        open_store(store).frames_of(KEY, np.arange(38))
    assert ("outside the dataset root" if how == "symlink" else "inside the source") in str(e.value), str(e.value)
    assert canary.atimes() == before


def test_a_hub_cache_snapshot_whose_files_link_into_its_own_blobs_ingests(v30, tmp_path):
    """The layout huggingface_hub's cache keeps (``datasets--A--B/snapshots/REV/...`` links into ``../../blobs``) is
    the repository's own: it ingests as a plain copy does, while a link out of the repository stays refused."""
    repo = tmp_path / "hub" / "datasets--local--tiny"
    snap = repo / "snapshots" / "abc123"
    shutil.copytree(v30, snap)
    (repo / "blobs").mkdir()
    for i, f in enumerate(sorted(p for p in snap.rglob("*") if p.is_file())):
        blob = repo / "blobs" / f"blob{i}"
        shutil.move(f, blob)
        f.symlink_to(blob)
    r = CliRunner().invoke(app, ["ingest", str(snap), "--out", str(tmp_path / "out")])
    assert r.exit_code == 0, r.output
    assert open_store(tmp_path / "out").states().shape == (38, 7)
    data = snap / "data/chunk-000/file-000.parquet"
    outside = tmp_path / "elsewhere.parquet"
    shutil.copy(data.resolve(), outside)
    data.unlink()
    data.symlink_to(outside)
    r = CliRunner().invoke(app, ["ingest", str(snap), "--out", str(tmp_path / "out2")])
    assert r.exit_code == 2 and "outside the dataset root" in r.output, r.output
