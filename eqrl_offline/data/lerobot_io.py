"""Columnar reading and validation of LeRobot-format datasets (codebase v3.0 and v2.1).

Reads parquet with pyarrow, never frame by frame through ``LeRobotDataset.__getitem__``.
Every problem is raised as :class:`EqrlError` naming the file and what was expected.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from eqrl_offline.errors import EqrlError
from eqrl_offline.fsutil import read_json_object

SUPPORTED_VERSIONS = ("v2.1", "v3.0")
INDEX_COLUMNS = ("index", "episode_index", "frame_index", "timestamp", "task_index")
_NUMERIC_DTYPES = {"float32", "float64", "int64", "int32", "int16", "int8", "uint8", "bool"}


@dataclass
class LeRobotSource:
    """What was read from a dataset root: frames in one Arrow table, episode and task metadata."""

    root: Path
    info: dict
    version: str
    frames: pa.Table
    episodes: list[dict]
    tasks: dict[int, str]
    meta_stats: dict = field(default_factory=dict)
    data_files: list[Path] = field(default_factory=list)
    meta_files: list[Path] = field(default_factory=list)
    obs_parts: list[tuple[str, int]] = field(default_factory=list)  # the features laid side by side in an observation row
    media: dict[str, str] = field(default_factory=dict)  # image feature -> "video" or "image" (embedded)


def read_info(root: Path) -> dict:
    """Read and check ``meta/info.json``: present, parseable, a supported ``codebase_version``."""
    root = Path(root)
    if not root.exists():
        raise EqrlError(root, "no such file or directory")
    if not root.is_dir():
        raise EqrlError(root, "not a directory; expected a LeRobot dataset root")
    info_path = root / "meta" / "info.json"
    if not info_path.is_file():
        raise EqrlError(root, "not a LeRobot dataset: meta/info.json is missing")
    info = read_json_object(info_path)
    if "features" not in info:
        raise EqrlError(info_path, "field 'features' is missing")
    if not isinstance(info["features"], dict) or not all(isinstance(v, dict) for v in info["features"].values()):
        raise EqrlError(info_path, f"field 'features' is a {type(info['features']).__name__}; expected an object of "
                                   "feature name -> {dtype, shape}")
    fps = info.get("fps", 0)
    if isinstance(fps, bool) or not isinstance(fps, int | float) or fps < 0:
        raise EqrlError(info_path, f"field 'fps' is {fps!r}; expected a number > 0")
    version = info.get("codebase_version")
    if version not in SUPPORTED_VERSIONS:
        raise EqrlError(info_path, f"codebase_version {version!r} is not supported; expected one of {', '.join(SUPPORTED_VERSIONS)}")
    return info


def vector_feature(info: dict, key: str, info_path: Path) -> tuple[int, str]:
    """Return (dim, dtype) of a 1-d numeric feature declared in info.json, or fail naming the key."""
    feats = info["features"]
    if key not in feats:
        raise EqrlError(info_path, f"feature {key!r} not found; features are: {', '.join(sorted(feats))}")
    spec = feats[key]
    shape = spec.get("shape")
    if not isinstance(shape, list) or len(shape) != 1 or not isinstance(shape[0], int) or shape[0] < 1:
        raise EqrlError(info_path, f"feature {key!r} has shape {shape}; expected a 1-d shape like [7]")
    if spec.get("dtype") not in _NUMERIC_DTYPES:
        raise EqrlError(info_path, f"feature {key!r} has dtype {spec.get('dtype')!r}; expected a numeric dtype")
    return shape[0], spec["dtype"]


def scalar_features(info: dict) -> list[str]:
    """Numeric shape-[1] features beyond the index columns (e.g. next.reward, next.success, next.done)."""
    out = []
    for k, spec in info["features"].items():
        if k in INDEX_COLUMNS:
            continue
        if spec.get("dtype") in _NUMERIC_DTYPES and spec.get("shape") in ([1], [1, 1]):
            out.append(k)
    return out


def list_data_files(root: Path, version: str) -> list[Path]:
    pattern = "chunk-*/file-*.parquet" if version == "v3.0" else "chunk-*/episode_*.parquet"
    files = sorted((root / "data").glob(pattern))
    if not files:
        raise EqrlError(root / "data", f"no data files matching data/{pattern}; the dataset is empty")
    return files


def _read_schema(path: Path) -> pa.Schema:
    try:
        return pq.read_schema(path)
    except (pa.ArrowInvalid, OSError) as e:
        raise EqrlError(path, f"corrupt or truncated parquet file ({_short(e)})") from None


def _read_parquet(path: Path, columns: list[str], schema: pa.Schema | None = None) -> pa.Table:
    schema = schema if schema is not None else _read_schema(path)
    missing = [c for c in columns if c not in schema.names]
    if missing:
        raise EqrlError(path, f"column(s) {', '.join(missing)} missing; columns are: {', '.join(schema.names)}")
    try:
        return pq.read_table(path, columns=columns, use_threads=False)  # row groups are per episode: threads cost more
    except (pa.ArrowInvalid, OSError) as e:
        raise EqrlError(path, f"corrupt or truncated parquet file ({_short(e)})") from None


def _short(e: Exception) -> str:
    return str(e).splitlines()[0][:160]


def _as_matrix(table: pa.Table, key: str, dim: int, path: Path) -> np.ndarray:
    """A list / fixed-size-list column of width ``dim`` as a float64 (n, dim) array, checked."""
    col = table.column(key).combine_chunks()
    typ = col.type
    if pa.types.is_fixed_size_list(typ):
        width = typ.list_size
    elif pa.types.is_list(typ) or pa.types.is_large_list(typ):
        lengths = pc.list_value_length(col).to_numpy(zero_copy_only=False)
        bad = np.flatnonzero(lengths != dim)
        if bad.size:
            raise EqrlError(path, f"column {key!r} row {int(bad[0])} has {int(lengths[bad[0]])} values; info.json declares shape [{dim}]")
        width = dim
    else:
        raise EqrlError(path, f"column {key!r} has type {typ}; expected a list of {dim} numbers")
    if width != dim:
        raise EqrlError(path, f"column {key!r} has width {width}; info.json declares shape [{dim}]")
    if col.null_count:
        raise EqrlError(path, f"column {key!r} has {col.null_count} null rows")
    vt = typ.value_type
    if not (pa.types.is_integer(vt) or pa.types.is_floating(vt)):
        raise EqrlError(path, f"column {key!r} holds {vt} values; expected numbers")
    values = pc.list_flatten(col).to_numpy(zero_copy_only=False).astype(np.float64)
    return values.reshape(len(col), dim)


ENV_STATE_KEY = "observation.environment_state"


def read_frames(root: Path, info: dict, state_key: str, action_key: str,
                env_key: str | None = None, image_keys: tuple[str, ...] = ()) -> tuple[pa.Table, list[Path]]:
    """Read every data file's needed columns into one table sorted by (episode_index, frame_index).

    State and action are returned as float32 fixed-size-list columns named ``observation.state`` / ``action``; with
    ``env_key`` (``observation.environment_state``, object poses) the observation row is [state, environment state],
    the layout the LeRobot adapters split again by the policy's own feature shapes. Embedded images (``image_keys``,
    dtype ``image``) come along as binary columns of their encoded bytes.
    """
    version = info["codebase_version"]
    info_path = root / "meta" / "info.json"
    s_dim, _ = vector_feature(info, state_key, info_path)
    e_dim = vector_feature(info, env_key, info_path)[0] if env_key else 0
    a_dim, _ = vector_feature(info, action_key, info_path)
    extras = scalar_features(info)
    files = list_data_files(root, version)
    parts = []
    for f in files:
        schema = _read_schema(f)
        present = set(schema.names)
        cols = [*INDEX_COLUMNS, state_key, action_key, *([env_key] if env_key else []), *image_keys] + [e for e in extras if e in present]
        t = _read_parquet(f, cols, schema)
        state = _as_matrix(t, state_key, s_dim, f)
        if env_key:
            state = np.concatenate([state, _as_matrix(t, env_key, e_dim, f)], axis=1)
        action = _as_matrix(t, action_key, a_dim, f)
        for name, arr in (("state", state), ("action", action)):
            if not np.isfinite(arr).all():
                row = int(np.flatnonzero(~np.isfinite(arr).all(axis=1))[0])
                key = state_key if name == "state" else action_key
                raise EqrlError(f, f"column {key!r} has NaN or Inf (first at row {row}); expected finite values")
        try:
            cols_out = {c: t.column(c).cast(pa.float64() if c == "timestamp" else pa.int64()) for c in INDEX_COLUMNS}
        except (pa.ArrowInvalid, pa.ArrowNotImplementedError) as e:
            raise EqrlError(f, f"an index column is not numeric ({_short(e)}); expected integers in {', '.join(INDEX_COLUMNS)}") from None
        cols_out["observation.state"] = _fixed_list(state.astype(np.float32))
        cols_out["action"] = _fixed_list(action.astype(np.float32))
        for e in extras:
            if e in present:
                cols_out[e] = _scalar_column(t.column(e))
        for k in image_keys:
            cols_out[k] = _image_bytes(t.column(k), k, f)
        parts.append(pa.table(cols_out))
    table = pa.concat_tables(parts, promote_options="default")
    if table.num_rows == 0:
        raise EqrlError(root / "data", "the dataset has no frames")
    order = pc.sort_indices(table, sort_keys=[("episode_index", "ascending"), ("frame_index", "ascending")])
    return table.take(order), files


def _fixed_list(arr: np.ndarray) -> pa.FixedSizeListArray:
    return pa.FixedSizeListArray.from_arrays(pa.array(arr.reshape(-1)), arr.shape[1])


def _image_bytes(col: pa.ChunkedArray, key: str, path: Path) -> pa.Array:
    """An embedded image column (LeRobot writes struct<bytes, path>) as its encoded bytes, one value per frame."""
    col = col.combine_chunks()
    if pa.types.is_struct(col.type) and col.type.get_field_index("bytes") >= 0:
        col = pc.struct_field(col, "bytes")
    if not (pa.types.is_binary(col.type) or pa.types.is_large_binary(col.type)):
        raise EqrlError(path, f"column {key!r} has type {col.type}; expected embedded images (struct<bytes, path>)")
    if col.null_count:
        raise EqrlError(path, f"column {key!r} has {col.null_count} frames without image bytes")
    return col.cast(pa.binary())


def _scalar_column(col: pa.ChunkedArray) -> pa.Array:
    col = col.combine_chunks()
    if pa.types.is_list(col.type) or pa.types.is_fixed_size_list(col.type):
        col = pc.list_flatten(col)
    if pa.types.is_boolean(col.type):
        return col
    return col.cast(pa.float64())


def read_episodes_meta(root: Path, version: str) -> tuple[list[dict], list[Path]]:
    """Episode records (episode_index, length, tasks) from meta/episodes (v3.0) or meta/episodes.jsonl (v2.1)."""
    if version == "v3.0":
        files = sorted((root / "meta" / "episodes").glob("chunk-*/file-*.parquet"))
        if not files:
            raise EqrlError(root / "meta" / "episodes", "no episode metadata files (expected chunk-*/file-*.parquet)")
        rows = []
        for f in files:
            rows += _read_parquet(f, ["episode_index", "length", "tasks"]).to_pylist()
        return rows, files
    path = root / "meta" / "episodes.jsonl"
    return _read_jsonl(path, ("episode_index", "length")), [path]


def read_tasks(root: Path, version: str) -> tuple[dict[int, str], list[Path]]:
    if version == "v3.0":
        path = root / "meta" / "tasks.parquet"
        if not path.is_file():
            raise EqrlError(path, "missing; expected the v3.0 task table")
        try:
            t = pq.read_table(path)
        except (pa.ArrowInvalid, OSError) as e:
            raise EqrlError(path, f"corrupt or truncated parquet file ({_short(e)})") from None
        if "task_index" not in t.column_names:
            raise EqrlError(path, "column 'task_index' missing")
        name_col = "task" if "task" in t.column_names else "__index_level_0__"
        if name_col not in t.column_names:
            raise EqrlError(path, "no 'task' column or index holding the task strings")
        return dict(zip(t.column("task_index").to_pylist(), t.column(name_col).to_pylist(), strict=True)), [path]
    path = root / "meta" / "tasks.jsonl"
    rows = _read_jsonl(path, ("task_index", "task"))
    return {r["task_index"]: r["task"] for r in rows}, [path]


def read_meta_stats(root: Path, version: str) -> tuple[dict, list[Path]]:
    """Dataset stats as LeRobot wrote them: meta/stats.json (v3.0) or per-episode stats aggregated (v2.1)."""
    if version == "v3.0":
        path = root / "meta" / "stats.json"
        if not path.is_file():
            return {}, []
        return read_json_object(path, "a JSON object of feature -> stats"), [path]
    path = root / "meta" / "episodes_stats.jsonl"
    if not path.is_file():
        return {}, []
    rows = _read_jsonl(path, ("episode_index", "stats"))
    return aggregate_episode_stats([r["stats"] for r in rows]), [path]


def aggregate_episode_stats(per_episode: list[dict]) -> dict:
    """Combine per-episode (mean, std, min, max, count) into dataset stats, as LeRobot's aggregate_stats does."""
    out: dict = {}
    keys = set().union(*(s.keys() for s in per_episode)) if per_episode else set()
    for k in keys:
        eps = [s[k] for s in per_episode if k in s and "mean" in s[k]]
        if not eps:
            continue
        n = np.array([np.asarray(e["count"]).reshape(-1)[0] for e in eps], dtype=np.float64)
        mean = np.stack([np.asarray(e["mean"], dtype=np.float64) for e in eps])
        var = np.stack([np.asarray(e["std"], dtype=np.float64) ** 2 for e in eps])
        w = (n / n.sum()).reshape(-1, *([1] * (mean.ndim - 1)))
        tot_mean = (w * mean).sum(0)
        tot_var = (w * (var + (mean - tot_mean) ** 2)).sum(0)
        out[k] = {
            "mean": tot_mean.tolist(),
            "std": np.sqrt(tot_var).tolist(),
            "min": np.min(np.stack([np.asarray(e["min"]) for e in eps]), 0).tolist(),
            "max": np.max(np.stack([np.asarray(e["max"]) for e in eps]), 0).tolist(),
            "count": [int(n.sum())],
        }
    return out


def _read_jsonl(path: Path, required: tuple[str, ...]) -> list[dict]:
    if not path.is_file():
        raise EqrlError(path, "missing; expected the v2.1 metadata file")
    rows = []
    for i, line in enumerate(path.read_text().splitlines(), 1):
        if not line.strip():
            continue
        try:
            row = json.loads(line)
        except json.JSONDecodeError as e:
            raise EqrlError(path, f"line {i} is not valid JSON ({e.msg})") from None
        for r in required:
            if r not in row:
                raise EqrlError(path, f"line {i} lacks field {r!r}")
        rows.append(row)
    return rows


def check_episodes(frames: pa.Table, episodes: list[dict], meta_path: Path, data_dir: Path) -> None:
    """Frame indices contiguous from 0 in every episode, and lengths equal to the metadata's."""
    ep = frames.column("episode_index").to_numpy()
    fi = frames.column("frame_index").to_numpy()
    starts = np.flatnonzero(np.r_[True, ep[1:] != ep[:-1]])
    lengths = np.diff(np.r_[starts, len(ep)])
    expected = np.concatenate([np.arange(n) for n in lengths])
    bad = np.flatnonzero(fi != expected)
    if bad.size:
        r = int(bad[0])
        raise EqrlError(data_dir, f"episode {int(ep[r])}: frame_index {int(fi[r])} where {int(expected[r])} was expected (frames must be contiguous from 0)")
    meta_len = {int(e["episode_index"]): int(e["length"]) for e in episodes}
    for e, n in zip(ep[starts].tolist(), lengths.tolist(), strict=True):
        if e not in meta_len:
            raise EqrlError(meta_path, f"episode {e} has frames in data/ but no metadata entry")
        if meta_len[e] != n:
            raise EqrlError(meta_path, f"episode {e}: length {meta_len[e]} in metadata, {n} frames in data/")
    empty = sorted(set(meta_len) - set(ep[starts].tolist()))
    if empty:
        raise EqrlError(meta_path, f"episode(s) {empty[:5]} have metadata (length {meta_len[empty[0]]}) but no frames in "
                                   "data/; the dataset is incomplete")


def read_dataset(root: Path, state_key: str = "observation.state", action_key: str = "action",
                 env_state: bool = True) -> LeRobotSource:
    """Read and validate a local LeRobot dataset root (v3.0 or v2.1); with ``env_state`` an
    ``observation.environment_state`` feature, when the dataset has one, is appended to the observation row."""
    root = Path(root)
    info = read_info(root)
    version = info["codebase_version"]
    env_key = ENV_STATE_KEY if env_state and ENV_STATE_KEY in info["features"] and state_key != ENV_STATE_KEY else None
    media = {k: v["dtype"] for k, v in info["features"].items() if v.get("dtype") in ("image", "video")}
    frames, data_files = read_frames(root, info, state_key, action_key, env_key,
                                     tuple(k for k, d in media.items() if d == "image"))
    episodes, ep_files = read_episodes_meta(root, version)
    check_episodes(frames, episodes, ep_files[0], root / "data")
    tasks, task_files = read_tasks(root, version)
    stats, stat_files = read_meta_stats(root, version)
    return LeRobotSource(
        root=root,
        info=info,
        version=version,
        frames=frames,
        episodes=episodes,
        tasks=tasks,
        meta_stats=stats,
        data_files=data_files,
        meta_files=[root / "meta" / "info.json", *ep_files, *task_files, *stat_files],
        obs_parts=[(state_key, vector_feature(info, state_key, root)[0])]
        + ([(env_key, vector_feature(info, env_key, root)[0])] if env_key else []),
        media=media,
    )
