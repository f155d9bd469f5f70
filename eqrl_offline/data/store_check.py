"""What the store reader checks before it trusts a store: the manifest's fields (types, sizes, finite numbers), the
tables' schemas against the manifest, and the episode table's row ranges. A store that fails is refused in one line
naming the file, with the fix (re-run ``eqrl ingest``); every later stage can then index without checking again."""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from eqrl_offline.data.media import MAX_SIDE
from eqrl_offline.data.paths import check_relative_file
from eqrl_offline.data.tables import int_column, read_failure
from eqrl_offline.errors import EqrlError

REINGEST = "; re-run 'eqrl ingest'"
STORE_FORMAT = 1
INT_COLUMNS = ("index", "episode_index", "frame_index", "task_index")


def _clip(v: object, n: int = 60) -> str:
    s = repr(v)
    return s if len(s) <= n else s[: n - 3] + "..."


def _int(v: object) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def check_manifest(m: dict, path: Path) -> dict:
    """``m`` (manifest.json, parsed) when every field a reader uses is there and well formed."""

    def bad(field: str, value: object, expected: str) -> EqrlError:
        return EqrlError(path, f"field {field!r} is {_clip(value)}; expected {expected}{REINGEST}")

    if m.get("format") != STORE_FORMAT or not _int(m.get("format")):
        raise EqrlError(path, f"store format {_clip(m.get('format'))}; expected {STORE_FORMAT}")
    fps = m.get("fps")
    if not (isinstance(fps, int | float) and not isinstance(fps, bool) and math.isfinite(fps) and fps > 0):
        raise bad("fps", fps, "a number > 0")
    for f in ("frames", "episodes"):
        if not _int(m.get(f)) or m[f] < 1:
            raise bad(f, m.get(f), "a whole number >= 1")
    feats = m.get("features")
    if not isinstance(feats, dict):
        raise bad("features", feats, "an object of feature -> {dtype, shape}")
    dims = {}
    for k in ("observation.state", "action"):
        shape = feats.get(k).get("shape") if isinstance(feats.get(k), dict) else None
        if not (isinstance(shape, list) and len(shape) == 1 and _int(shape[0]) and shape[0] >= 1):
            raise bad(f"features.{k}.shape", shape, "a 1-d shape like [7]")
        dims[k] = shape[0]
    stats = m.get("stats")
    for k, dim in dims.items():
        entry = stats.get(k) if isinstance(stats, dict) else None
        for s in ("mean", "std", "min", "max"):
            v = entry.get(s) if isinstance(entry, dict) else None
            ok = isinstance(v, list) and len(v) == dim and all(isinstance(x, int | float) and not isinstance(x, bool)
                                                               and math.isfinite(x) for x in v)
            if not ok:
                raise bad(f"stats.{k}.{s}", v, f"{dim} finite numbers")
        others = {s: v for s, v in entry.items() if s not in ("mean", "std", "min", "max")}
        for s, v in others.items():  # count, or another stat: Store.stats hands every one out as an array
            if not (isinstance(v, list) and v and all(isinstance(x, int | float) and not isinstance(x, bool)
                                                      and math.isfinite(x) for x in v)):
                raise bad(f"stats.{k}.{s}", v, "a list of finite numbers")
    if not isinstance(m.get("source_fingerprint"), str):
        raise bad("source_fingerprint", m.get("source_fingerprint"), "a string")
    tasks = m.get("tasks", {})
    if not isinstance(tasks, dict) or not all(re.fullmatch(r"-?[0-9]{1,18}", k) and isinstance(v, str) for k, v in tasks.items()):
        raise bad("tasks", tasks, "an object of task index -> task string")
    parts = m.get("obs_parts", [])
    if not isinstance(parts, list) or not all(isinstance(p, list) and len(p) == 2 and isinstance(p[0], str)
                                              and _int(p[1]) and p[1] > 0 for p in parts):
        raise bad("obs_parts", parts, "a list of [feature, dim]")
    if parts and sum(p[1] for p in parts) != dims["observation.state"]:
        raise bad("obs_parts", parts, f"parts adding up to the state's {dims['observation.state']} values")
    if not isinstance(m.get("source", ""), str):
        raise bad("source", m.get("source"), "the path of the source dataset")
    _check_media(m, path, bad)
    return m


def _check_media(m: dict, path: Path, bad) -> None:
    media = m.get("media", {})
    if not isinstance(media, dict):
        raise bad("media", media, "an object of image feature -> {storage, shape}")
    for key, e in media.items():
        if not isinstance(e, dict) or e.get("storage") not in ("embedded", "video"):
            raise bad(f"media.{key}", e, "{storage: 'embedded' or 'video', shape: [C, H, W]}")
        shape = e.get("shape")
        if not (isinstance(shape, list) and len(shape) == 3 and all(_int(v) and 0 < v <= MAX_SIDE for v in shape)):
            raise bad(f"media.{key}.shape", shape, f"[C, H, W], each at most {MAX_SIDE}")
        if e["storage"] == "video":
            files = e.get("files")
            if not isinstance(files, dict) or not files or not all(_int(v) and v >= 0 for v in files.values()):
                raise bad(f"media.{key}.files", files, "an object of video path -> size in bytes")
            for rel in files:
                check_relative_file(path, rel, f"media.{key}.files names video")
            src = m.get("source")
            if not isinstance(src, str) or not Path(src).is_absolute():
                raise bad("source", src, "the absolute path of the source dataset (its videos hold the frames)")


def check_frames_schema(schema: pa.Schema, m: dict, path: Path) -> None:
    """frames.parquet holds state and action as ingest writes them (fixed-size lists of floats of the manifest's
    widths) and integer index columns, each column once."""
    dup = sorted({c for c in schema.names if schema.names.count(c) > 1})
    if dup:
        raise EqrlError(path, f"column {dup[0]!r} appears {schema.names.count(dup[0])} times; not a store table{REINGEST}")
    for k in ("observation.state", "action"):
        t = schema.field(k).type
        dim = m["features"][k]["shape"][0]
        if not (pa.types.is_fixed_size_list(t) and pa.types.is_floating(t.value_type) and t.list_size == dim):
            raise EqrlError(path, f"column {k!r} has type {t}; expected {dim} floats per row (the manifest's shape)"
                                  f"{REINGEST}")
    for c in INT_COLUMNS:
        if c in schema.names and not pa.types.is_integer(schema.field(c).type):
            raise EqrlError(path, f"column {c!r} has type {schema.field(c).type}; expected integers{REINGEST}")


def check_frames_table(t: pa.Table, path: Path) -> pa.Table:
    """frames.parquet read whole: its index columns hold an integer in every row (task strings, episode rows and
    strides index by them)."""
    for c in INT_COLUMNS:
        if c in t.column_names and t.column(c).null_count:
            raise EqrlError(path, f"column {c!r} has {t.column(c).null_count} null rows; ingest writes none{REINGEST}")
    return t


def check_episode_table(t: pa.Table, frames: int, m: dict, path: Path) -> None:
    """One row per episode whose [from_row, to_row) ranges tile the frames in order, lengths agreeing."""
    for c in ("episode_index", "from_row", "to_row", "length", "task_index"):
        if c in t.column_names and not pa.types.is_integer(t.schema.field(c).type):
            raise EqrlError(path, f"column {c!r} has type {t.schema.field(c).type}; expected integers{REINGEST}")
    if t.num_rows != m["episodes"]:
        raise EqrlError(path, f"holds {t.num_rows} episodes, the manifest says {m['episodes']}{REINGEST}")
    ep = int_column(t, "episode_index", path, 0, REINGEST)
    lo, hi = int_column(t, "from_row", path, 0, REINGEST), int_column(t, "to_row", path, 0, REINGEST)
    n = int_column(t, "length", path, 1, REINGEST)
    ends = np.r_[lo[1:], frames]
    if lo[0] != 0 or (hi - lo != n).any() or (hi != ends).any():
        i = int(np.flatnonzero((hi - lo != n) | (hi != ends))[0]) if lo[0] == 0 else 0
        raise EqrlError(path, f"episode row {i} spans rows {int(lo[i])}..{int(hi[i])} with length {int(n[i])}; expected "
                              f"ranges that tile the store's {frames} frames in order{REINGEST}")
    if len(np.unique(ep)) != len(ep):
        raise EqrlError(path, f"an episode index appears twice; expected one row per episode{REINGEST}")
    if "task_index" in t.column_names:
        int_column(t, "task_index", path, None, REINGEST)


def check_frame_order(t: pa.Table, ep: pa.Table, path: Path) -> None:
    """frames.parquet's episode_index and frame_index (``t``) agree with the episode table: episode e's rows are its
    frames 0..length-1, in order (a row shuffled or moved would pair states with the wrong episode)."""
    for c in ("episode_index", "frame_index"):
        if t.column(c).null_count:
            raise EqrlError(path, f"column {c!r} has {t.column(c).null_count} null rows; ingest writes none{REINGEST}")
    lengths = ep.column("length").to_numpy()
    want_ep = np.repeat(ep.column("episode_index").to_numpy(), lengths)
    want_fi = np.arange(len(want_ep)) - np.repeat(ep.column("from_row").to_numpy(), lengths)
    have_ep, have_fi = t.column("episode_index").to_numpy(), t.column("frame_index").to_numpy()
    bad = np.flatnonzero((have_ep != want_ep) | (have_fi != want_fi))
    if bad.size:
        r = int(bad[0])
        raise EqrlError(path, f"row {r} is frame {int(have_fi[r])} of episode {int(have_ep[r])}; the episode table puts "
                              f"frame {int(want_fi[r])} of episode {int(want_ep[r])} there{REINGEST}")


def read_metadata(path: Path):
    """The footer of a store table, or one line naming it."""
    try:
        md = pq.read_metadata(path)
        return md, md.schema.to_arrow_schema()
    except Exception as e:  # noqa: BLE001 - pyarrow raises several types for a damaged footer
        raise read_failure(e, path, hint=REINGEST) from None
