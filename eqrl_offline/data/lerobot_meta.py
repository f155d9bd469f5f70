"""A LeRobot dataset's metadata tables beside its frames: episodes, tasks and stats (v3.0 parquet and JSON, v2.1 JSON
lines), each value checked for its type before use, each file checked to lie inside the dataset root."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from eqrl_offline.data.paths import dataset_file, inside
from eqrl_offline.data.tables import int_column, read_parquet
from eqrl_offline.errors import EqrlError
from eqrl_offline.fsutil import read_json_object

STATS = ("mean", "std", "min", "max")


def _is_int(v: object) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def read_jsonl(path: Path, required: dict[str, type | tuple], root: Path) -> list[dict]:
    """The JSON objects of a JSON-lines file, each with the ``required`` fields of the given types (``int`` means a
    whole number, not a bool)."""
    inside(root, path)
    if not path.is_file():
        raise EqrlError(path, "missing; expected the v2.1 metadata file")
    try:
        text = path.read_text()
    except UnicodeDecodeError as e:
        raise EqrlError(path, f"not UTF-8 text (byte {e.start}); expected JSON lines") from None
    rows = []
    for i, line in enumerate(text.splitlines(), 1):
        if not line.strip():
            continue
        try:
            row = json.loads(line)
        except json.JSONDecodeError as e:
            raise EqrlError(path, f"line {i} is not valid JSON ({e.msg})") from None
        except RecursionError:
            raise EqrlError(path, f"line {i} is nested too deeply; expected a flat JSON object") from None
        if not isinstance(row, dict):
            raise EqrlError(path, f"line {i} is a JSON {type(row).__name__}; expected an object")
        for r, typ in required.items():
            if r not in row:
                raise EqrlError(path, f"line {i} lacks field {r!r}")
            v = row[r]
            if not (_is_int(v) if typ is int else isinstance(v, typ)):
                name = "a whole number" if typ is int else f"a {typ.__name__}" if isinstance(typ, type) else \
                    "a " + " or ".join(t.__name__ for t in typ)
                raise EqrlError(path, f"line {i}: field {r!r} is {_clip(v)}; expected {name}")
        rows.append(row)
    return rows


def _clip(v: object, n: int = 60) -> str:
    s = repr(v)
    return s if len(s) <= n else s[: n - 3] + "..."


def read_episodes_meta(root: Path, version: str) -> tuple[list[dict], list[Path]]:
    """Episode records (episode_index, length) from meta/episodes (v3.0) or meta/episodes.jsonl (v2.1); an episode
    listed twice is refused."""
    if version == "v3.0":
        files = sorted((root / "meta" / "episodes").glob("chunk-*/file-*.parquet"))
        if not files:
            raise EqrlError(root / "meta" / "episodes", "no episode metadata files (expected chunk-*/file-*.parquet)")
        rows = []
        for f in files:
            t = read_parquet(dataset_file(root, f, "a parquet episode table"), ["episode_index", "length", "tasks"])
            ep, n = int_column(t, "episode_index", f, 0), int_column(t, "length", f)
            rows += [{"episode_index": int(e), "length": int(k), "_file": f} for e, k in zip(ep, n, strict=True)]
    else:
        files = [root / "meta" / "episodes.jsonl"]
        rows = [r | {"_file": files[0]} for r in read_jsonl(files[0], {"episode_index": int, "length": int}, root)]
    seen: dict[int, Path] = {}
    for r in rows:
        e = r.pop("_file")
        if r["episode_index"] in seen:
            raise EqrlError(e, f"episode {r['episode_index']} is listed twice; expected one metadata entry per episode")
        seen[r["episode_index"]] = e
    return rows, files


def read_tasks(root: Path, version: str) -> tuple[dict[int, str], list[Path]]:
    """task_index -> task string, from meta/tasks.parquet (v3.0) or meta/tasks.jsonl (v2.1); each index once."""
    if version == "v3.0":
        path = inside(root, root / "meta" / "tasks.parquet")
        if not path.is_file():
            raise EqrlError(path, "missing; expected the v3.0 task table")
        t = read_parquet(path)
        if "task_index" not in t.column_names:
            raise EqrlError(path, "column 'task_index' missing")
        name_col = "task" if "task" in t.column_names else "__index_level_0__"
        if name_col not in t.column_names:
            raise EqrlError(path, "no 'task' column or index holding the task strings")
        idx = int_column(t, "task_index", path, 0).tolist()
        names = t.column(name_col).to_pylist()
        if not all(isinstance(s, str) for s in names):
            raise EqrlError(path, f"column {name_col!r} holds {t.column(name_col).type} values; expected task strings")
        pairs = list(zip(idx, names, strict=True))
    else:
        path = root / "meta" / "tasks.jsonl"
        pairs = [(r["task_index"], r["task"]) for r in read_jsonl(path, {"task_index": int, "task": str}, root)]
    out: dict[int, str] = {}
    for i, s in pairs:
        if i in out:
            raise EqrlError(path, f"task index {i} is listed twice; expected each task once")
        out[i] = s
    return out, [path]


def read_meta_stats(root: Path, version: str, dims: dict[str, int]) -> tuple[dict, list[Path]]:
    """The dataset's own stats of the features in ``dims`` (feature -> dim): meta/stats.json (v3.0) or the per-episode
    stats aggregated (v2.1); a feature the file lacks is left out, one it has must be well formed."""
    if version == "v3.0":
        path = inside(root, root / "meta" / "stats.json")
        if not path.is_file():
            return {}, []
        raw = read_json_object(path, "a JSON object of feature -> stats")
        return {k: _stat_arrays(raw[k], dims[k], path, k) for k in dims if k in raw}, [path]
    path = inside(root, root / "meta" / "episodes_stats.jsonl")
    if not path.is_file():
        return {}, []
    rows = read_jsonl(path, {"episode_index": int, "stats": dict}, root)
    per_episode = []
    for i, r in enumerate(rows, 1):
        per_episode.append({k: _stat_arrays(r["stats"][k], dims[k], path, k, line=i, count=True)
                            for k in dims if k in r["stats"]})
    return aggregate_episode_stats(per_episode), [path]


def _stat_arrays(entry: object, dim: int, path: Path, key: str, line: int | None = None, count: bool = False) -> dict:
    """A feature's stats as float64 arrays of ``dim`` finite values (and a positive count when ``count``)."""
    at = f"line {line}: " if line else ""
    if not isinstance(entry, dict):
        raise EqrlError(path, f"{at}the stats of {key!r} are {_clip(entry)}; expected an object of mean, std, min, max")
    out = {}
    for s in STATS + (("count",) if count else ()):
        if s not in entry:
            if s == "count":
                raise EqrlError(path, f"{at}the stats of {key!r} lack 'count'")
            continue
        try:
            a = np.asarray(entry[s], dtype=np.float64).reshape(-1)
        except (TypeError, ValueError, OverflowError):
            raise EqrlError(path, f"{at}{key!r} {s} is {_clip(entry[s])}; expected a list of numbers") from None
        want = 1 if s == "count" else dim
        if a.size != want:
            raise EqrlError(path, f"{at}{key!r} {s} has {a.size} values; expected {want} (info.json's shape)")
        if not np.isfinite(a).all() or (s == "count" and not a[0] > 0) or (s == "std" and (a < 0).any()):
            raise EqrlError(path, f"{at}{key!r} {s} is {_clip(entry[s])}; expected finite numbers"
                                  + (" > 0" if s == "count" else " >= 0" if s == "std" else ""))
        out[s] = a
    return out


def aggregate_episode_stats(per_episode: list[dict]) -> dict:
    """Combine per-episode (mean, std, min, max, count) into dataset stats, as LeRobot's aggregate_stats does."""
    out: dict = {}
    keys = sorted(set().union(*(s.keys() for s in per_episode))) if per_episode else []
    for k in keys:
        eps = [s[k] for s in per_episode if k in s and all(n in s[k] for n in (*STATS, "count"))]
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
            "count": [int(n.sum())] if math.isfinite(n.sum()) else [0],
        }
    return out
