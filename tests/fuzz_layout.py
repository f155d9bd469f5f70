"""Mutations that know the layout of a LeRobot dataset or an eqrl store (tests/fuzz_mutations.py has the generic
ones): info.json and manifest fields given values that disagree with the rest, poisoned path templates and feature
keys, symlinks out of and inside the root, files removed, turned into folders, FIFOs or broken links, or split."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
from fuzz_mutations import WEIRD, _read, _regular, write_like

TEMPLATE_BITS = ["../", "/", "{video_key.__class__}", "{video_key[0]}", "{video_key!r}", "{chunk_index:>9}",
                 "{episode_index}", "{chunk_index}", "{0}", "{}", "{", "}", "{file_index:{chunk_index}}", "\x00",
                 "{chunk_index:,}", "..", "{episode_chunk:03d}", "é", "{video_key:>20}", "~/"]


# ---- paths: templates, symlinks, feature keys --------------------------------------------------------------------------
def poison_template(info_path: Path, ch) -> str:
    if not _regular(info_path):
        return "info.json not a regular file"
    info = json.loads(info_path.read_text())
    field = ch.choice(["data_path", "video_path"])
    t = info.get(field) if isinstance(info.get(field), str) else "videos/{video_key}/x.mp4"
    bit = ch.choice(TEMPLATE_BITS)
    mode = ch.choice(["prefix", "replace_field", "append", "absolute"])
    if mode == "prefix":
        t = bit + t
    elif mode == "append":
        t = t + bit
    elif mode == "absolute":
        t = "/" + str(info_path.parents[2] / "outside") + "/" + t
    else:
        a, b = t.find("{"), t.find("}")
        t = t[:a] + bit + t[b + 1:] if 0 <= a < b else bit + t
    info[field] = t
    info_path.write_text(json.dumps(info))
    return f"{field} = {t!r}"


def symlink_out(root: Path, ch) -> str:
    """A file or folder of the dataset moved outside its root and linked back (absolute or relative link)."""
    files = sorted(p for p in root.rglob("*") if p != root)
    if not files:
        return "nothing to link"
    p = ch.choice(files)
    outside = root.parent / "outside" / p.relative_to(root)
    outside.parent.mkdir(parents=True, exist_ok=True)
    if outside.exists():
        return "already linked"
    shutil.move(p, outside)
    target = outside if ch.int(0, 1) else os.path.relpath(outside, p.parent)
    p.symlink_to(target, target_is_directory=outside.is_dir())
    return f"{p.relative_to(root)} -> {target}"


def symlink_inside(root: Path, ch) -> str:
    """A file replaced by a link to a copy elsewhere inside the root (allowed)."""
    files = sorted(p for p in root.rglob("*") if p.is_file() and not p.is_symlink())
    if not files:
        return "nothing to link"
    p = ch.choice(files)
    alias = root / ".aliases" / p.relative_to(root)
    alias.parent.mkdir(parents=True, exist_ok=True)
    shutil.move(p, alias)
    p.symlink_to(os.path.relpath(alias, p.parent))
    return f"{p.relative_to(root)} -> inside copy"


def poison_video_key(root: Path, ch) -> str:
    """A video feature renamed to a key that walks out of the root, the episode table's columns renamed with it."""
    info_path = root / "meta" / "info.json"
    if not _regular(info_path):
        return "info.json not a regular file"
    info = json.loads(info_path.read_text())
    keys = [k for k, v in info.get("features", {}).items() if isinstance(v, dict) and v.get("dtype") == "video"]
    if not keys:
        return "no video feature"
    old = keys[0]
    new = ch.choice(["../../outside", "a/../../../x", "/abs/key", "..", "k\x00", "{chunk_index}"])
    info["features"][new] = info["features"].pop(old)
    info_path.write_text(json.dumps(info))
    for f in sorted((root / "meta" / "episodes").glob("chunk-*/file-*.parquet")):
        try:
            t = pq.read_table(f)
        except Exception:  # noqa: BLE001
            continue
        pq.write_table(t.rename_columns([c.replace(f"videos/{old}/", f"videos/{new}/") for c in t.column_names]), f)
    return f"video key {old!r} -> {new!r}"


def poison_store_paths(store: Path, ch) -> str:
    """A store's frame locations or the manifest's video list pointing out of the source root."""
    bad = ch.choice(["../outside.mp4", "/etc/hostname", "videos/../../x.mp4", "", "a\x00b"])
    target = ch.choice(["images", "manifest_files", "manifest_source"])
    if target == "images":
        f = store / "images.parquet"
        if not f.is_file():
            return "no images.parquet"
        got = _read(f)
        if got is None:
            return "unreadable already"
        t, sizes = got
        files = [c for c in t.column_names if c.endswith("@file")]
        if not files:
            return "no video locations"
        c = files[0]
        t = t.set_column(t.column_names.index(c), c, pa.array([bad] * t.num_rows, pa.string()))
        write_like(t, f, sizes)
        return f"{c} = {bad!r}"
    if not _regular(store / "manifest.json"):
        return "manifest not a regular file"
    m = json.loads((store / "manifest.json").read_text())
    if target == "manifest_source":
        m["source"] = ch.choice(["relative/dir", "/nonexistent", str(store / "manifest.json"), ""])
        what = f"source = {m['source']!r}"
    else:
        vids = [k for k, v in m.get("media", {}).items() if v.get("storage") == "video"]
        if not vids:
            return "no video media"
        m["media"][vids[0]]["files"] = {bad: 1978}
        what = f"media files = {bad!r}"
    (store / "manifest.json").write_text(json.dumps(m))
    return what


# ---- the fields a reader leans on, given values that disagree with the rest ------------------------------------------
SHAPES = [[8], [6], [7, 1], [], [0], [-1], [2**40], ["7"], [7.0], None, [48, 64], [3, 48, 64], [1, 1, 1], [4, 4, 3],
          [100000, 100000, 3], [48, 64, 1], [16, 16, 4], [2**31, 1, 3]]
DTYPES = ["float32", "float64", "int64", "uint8", "bool", "string", "video", "image", None, 7, "float16"]


def edit_info(info: dict, ch) -> str:
    """meta/info.json: fps, version, chunk size, totals, a feature's shape or dtype, a feature removed or added."""
    feats = info.get("features")
    if not isinstance(feats, dict) or not feats or not all(isinstance(v, dict) for v in feats.values()):
        return "features unusable already"
    field = ch.choice(["fps", "codebase_version", "chunks_size", "total_episodes", "shape", "dtype", "remove", "add",
                       "names"])
    if field == "fps":
        info["fps"] = ch.choice([0, -20, 1e-300, 1e300, True, "20", float("nan"), float("inf"), 20.5, None])
        return f"fps = {info['fps']!r}"
    if field == "codebase_version":
        info[field] = ch.choice(["v2.1", "v3.0", "v2.0", "3.0", None, 3])
        return f"codebase_version = {info[field]!r}"
    if field in ("chunks_size", "total_episodes"):
        info[field] = ch.choice([0, -1, 1, "x", None, 2**64, 1.5, 2])
        return f"{field} = {info[field]!r}"
    key = ch.choice(sorted(feats))
    if field == "shape":
        feats[key]["shape"] = ch.choice(SHAPES)
        return f"{key}.shape = {feats[key]['shape']!r}"
    if field == "dtype":
        feats[key]["dtype"] = ch.choice(DTYPES)
        return f"{key}.dtype = {feats[key]['dtype']!r}"
    if field == "names":
        feats[key]["names"] = ch.choice([["channels", "height", "width"], None, "x", [1, 2], {"a": 1}])
        return f"{key}.names = {feats[key]['names']!r}"
    if field == "remove":
        del feats[key]
        return f"{key} removed"
    new = ch.choice(["observation.environment_state", "observation.images.extra", "next.reward", "next.success"])
    feats[new] = {"dtype": ch.choice(DTYPES), "shape": ch.choice(SHAPES)}
    return f"{new} added as {feats[new]}"


def _edited(path: Path, fn) -> str:
    """Apply ``fn`` to the parsed JSON object at ``path`` and write it back."""
    if not _regular(path):
        return "not a regular file"
    try:
        doc = json.loads(path.read_text())
        assert isinstance(doc, dict)
    except Exception:  # noqa: BLE001
        return "unreadable already"
    what = fn(doc)
    path.write_text(json.dumps(doc))
    return what


def edit_info_file(path: Path, ch) -> str:
    return _edited(path, lambda doc: edit_info(doc, ch))


def edit_manifest(path: Path, ch) -> str:
    """A store's manifest.json: format, fps, counts, feature shapes, stats, tasks, media, observation parts."""

    def fn(m):
        field = ch.choice(["format", "fps", "frames", "episodes", "shape", "stats", "tasks", "media", "obs_parts",
                           "source_fingerprint", "remove"])
        if field == "remove":
            k = ch.choice(sorted(m))
            del m[k]
            return f"{k} removed"
        if field == "shape":
            k = ch.choice(["observation.state", "action"])
            m.setdefault("features", {}).setdefault(k, {})["shape"] = ch.choice(SHAPES)
            return f"features.{k}.shape = {m['features'][k]['shape']!r}"
        if field == "stats":
            k = ch.choice(["observation.state", "action"])
            s = ch.choice(["mean", "std", "min", "max", "count"])
            v = ch.choice([[0.0] * 6, [float("nan")] * 7, None, "x", [], [[0.0] * 7], [1e400] * 7, 3])
            m.setdefault("stats", {}).setdefault(k, {})[s] = v
            return f"stats.{k}.{s} = {v!r}"
        if field == "media":
            media = m.get("media") or {}
            if not media:
                m["media"] = ch.choice([{"observation.images.x": {"storage": "video", "shape": [3, 4, 4]}}, [], "x"])
                return "media invented"
            k = ch.choice(sorted(media))
            sub = ch.choice(["storage", "shape", "files", "whole"])
            if sub == "whole":
                media[k] = ch.choice(WEIRD)
            elif sub == "files":
                media[k]["files"] = ch.choice([{}, {"videos/nope.mp4": 1}, [], None, {k2: -1 for k2 in media[k].get("files", {})}])
            else:
                media[k][sub] = ch.choice([["embedded"], "embedded", "video", "other", [3, 48, 64], [3, 16, 16], [1, 2], None,
                                           [3, 100000, 100000], [3, 2**40, 1]])
            return f"media.{k}.{sub} changed"
        values = {"format": [0, 2, "1", None, 1.0], "fps": [0, -1, "20", None, float("nan"), 1e400, True],
                  "frames": [0, -1, 37, 39, 10**9, "38", None], "episodes": [0, 2, -1, None],
                  "tasks": [{}, {"x": "t"}, {"0": 7}, [], None, {"0": None}],
                  "obs_parts": [[], [["observation.state", 8]], "x", [[1, 2, 3]], None],
                  "source_fingerprint": [None, 7, ""]}[field]
        m[field] = ch.choice(values)
        return f"{field} = {m[field]!r}"

    return _edited(path, fn)


def split_data_file(root: Path, ch) -> str:
    """A data file cut in two at a random row, the second half a new file of the dataset's own naming (valid)."""
    files = sorted(p for p in (root / "data").rglob("*.parquet") if p.is_file() and not p.is_symlink())
    if not files:
        return "no data file"
    f = ch.choice(files)
    got = _read(f)
    if got is None or got[0].num_rows < 2:
        return "unreadable or too short"
    t = got[0]
    cut = ch.int(1, t.num_rows - 1)
    name = "file-999.parquet" if f.name.startswith("file-") else "episode_999999.parquet"
    pq.write_table(t.slice(0, cut), f)
    pq.write_table(t.slice(cut), f.parent / name)
    return f"{f.relative_to(root)} split at row {cut} into {name}"


def break_file(root: Path, ch) -> str:
    """A file removed, replaced by a folder, a FIFO (a reader that opens it waits forever), a symlink loop or a
    dangling link."""
    files = sorted(p for p in root.rglob("*") if p.is_file() and not p.is_symlink())
    if not files:
        return "no files"
    p = ch.choice(files)
    how = ch.choice(["remove", "folder", "fifo", "loop", "dangling"])
    p.unlink()
    if how == "folder":
        p.mkdir()
        (p / "part-0.parquet").write_bytes(b"PAR1")
    elif how == "fifo":
        os.mkfifo(p)
    elif how == "loop":
        p.symlink_to(p.name)
    elif how == "dangling":
        p.symlink_to(p.name + ".gone")
    return f"{p.relative_to(root)}: {how}"
