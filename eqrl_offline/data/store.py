"""The analysis store: ``frames.parquet``, ``episodes.parquet`` and ``manifest.json``, written atomically.

The store is what every later stage reads (score, train-base, train-offline, viz). It holds the
frames (state, action, index columns, scalar extras such as ``next.success``), one row per episode,
and a manifest with fps, the feature schema, recomputed stats, tasks, a source fingerprint and the
tool version.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import polars as pl
import pyarrow as pa
import pyarrow.parquet as pq

from eqrl_offline import __version__
from eqrl_offline.data.inputs import Inputs, InputSpec, fit_frames
from eqrl_offline.data.lerobot_io import LeRobotSource, read_dataset
from eqrl_offline.data.media import IMAGES_FILE, FrameReader, image_refs, write_refs
from eqrl_offline.data.store_check import (
    REINGEST,
    STORE_FORMAT,
    check_episode_table,
    check_frame_order,
    check_frames_schema,
    check_frames_table,
    check_manifest,
    read_metadata,
)
from eqrl_offline.data.tables import PAGE_CHECKSUMS, read_parquet, to_polars
from eqrl_offline.errors import EqrlError
from eqrl_offline.fsutil import atomic_dir, check_out, read_json_object, write_json_atomic
from eqrl_offline.ranges import parse_int_set


def fingerprint(files: list[Path], root: Path) -> str:
    """sha256 over the relative path and the bytes of every meta and data file, in sorted order."""
    h = hashlib.sha256()
    for f in sorted(set(files)):
        h.update(str(f.relative_to(root)).encode())
        with open(f, "rb") as fh:
            for block in iter(lambda: fh.read(1 << 20), b""):
                h.update(block)
    return h.hexdigest()


def vector_stats(x: np.ndarray) -> dict:
    """Per-dimension mean, std (population, as LeRobot), min, max and count."""
    return {
        "mean": x.mean(0).tolist(),
        "std": x.std(0).tolist(),
        "min": x.min(0).tolist(),
        "max": x.max(0).tolist(),
        "count": [int(x.shape[0])],
    }


def compare_stats(ours: dict, theirs: dict) -> dict:
    """Max absolute difference of mean/std/min/max against the dataset's own stats (None where absent)."""
    out = {}
    for stat in ("mean", "std", "min", "max"):
        if stat in theirs:
            a = np.asarray(ours[stat], dtype=np.float64)
            b = np.asarray(theirs[stat], dtype=np.float64).reshape(a.shape)
            out[stat] = float(np.max(np.abs(a - b)))
    return out


def parse_episode_selection(text: str | None, flag: str = "--episode-ids") -> list[int] | None:
    """Episode indices in the one integer-set grammar (``eqrl_offline/ranges.py``; ranges are inclusive:
    ``0:9`` is ten episodes); None or empty means all."""
    if text is None or text.strip() == "":
        return None
    return parse_int_set(text, flag, min_value=0)


def _select(src: LeRobotSource, episodes: list[int] | None) -> tuple[pa.Table, list[dict]]:
    if episodes is None:
        return src.frames, src.episodes
    have = {int(e["episode_index"]) for e in src.episodes}
    missing = [e for e in episodes if e not in have]
    if missing:
        raise EqrlError("--episode-ids", f"episode(s) {missing[:5]} not in {src.root} (it has {len(have)} episodes)")
    mask = pa.compute.is_in(src.frames.column("episode_index"), pa.array(episodes, pa.int64()))
    return src.frames.filter(mask), [e for e in src.episodes if int(e["episode_index"]) in set(episodes)]


def episodes_table(frames: pa.Table, meta: list[dict], tasks: dict[int, str]) -> pa.Table:
    """One row per episode: index, length, row range in frames, task, and success when the data has it."""
    df = pl.from_arrow(frames.select(["episode_index", "task_index"]))
    df = df.with_row_index("row")
    agg = df.group_by("episode_index", maintain_order=True).agg(
        pl.col("row").min().alias("from_row"),
        (pl.col("row").max() + 1).alias("to_row"),
        pl.len().alias("length"),
        pl.col("task_index").first().alias("task_index"),
    )
    if "next.success" in frames.column_names:
        succ = pl.from_arrow(frames.select(["episode_index", "next.success"])).group_by("episode_index", maintain_order=True).agg(
            (pl.col("next.success").cast(pl.Float64).max() > 0.5).alias("success")
        )
        agg = agg.join(succ, on="episode_index", how="left")
    agg = agg.with_columns(pl.col("task_index").map_elements(lambda i: tasks.get(int(i), ""), return_dtype=pl.Utf8).alias("task"))
    return agg.with_columns(pl.col("from_row", "to_row", "length").cast(pl.Int64)).to_arrow()


def _joined_stats(stats: dict, keys: list[str]) -> dict:
    """The source's stats of an observation row laid out as ``keys`` side by side (empty if any part has none)."""
    parts = [stats.get(k) for k in keys]
    if not all(isinstance(p, dict) for p in parts):
        return {}
    common = [n for n in ("mean", "std", "min", "max") if all(n in p for p in parts)]
    return {n: np.concatenate([np.atleast_1d(np.asarray(p[n], dtype=np.float64)) for p in parts]).tolist() for n in common}


def ingest(
    source: Path,
    out: Path,
    episodes: str | None = None,
    state_key: str = "observation.state",
    action_key: str = "action",
    force: bool = False,
    env_state: bool = True,
) -> dict:
    """Read a LeRobot dataset root and write the store at ``out``; returns the manifest."""
    out = Path(out)
    check_out(out, force, kind="dir")
    selection = parse_episode_selection(episodes)
    src = read_dataset(Path(source), state_key=state_key, action_key=action_key, env_state=env_state)
    frames, meta = _select(src, selection)
    refs, media = image_refs(src.root, src.info, src.media, frames)
    frames = frames.drop_columns([k for k in src.media if k in frames.column_names])
    state = np.asarray(frames.column("observation.state").combine_chunks().flatten()).reshape(frames.num_rows, -1)
    action = np.asarray(frames.column("action").combine_chunks().flatten()).reshape(frames.num_rows, -1)
    stats = {"observation.state": vector_stats(state.astype(np.float64)), "action": vector_stats(action.astype(np.float64))}
    meta_stats = {"observation.state": _joined_stats(src.meta_stats, [k for k, _ in src.obs_parts]),
                  "action": src.meta_stats.get(action_key, {})}
    ep_table = episodes_table(frames, meta, src.tasks)
    manifest = {
        "format": STORE_FORMAT,
        "tool": "eqrl-offline",
        "tool_version": __version__,
        "source": str(Path(source).resolve()),
        "codebase_version": src.version,
        "fps": float(src.info.get("fps", 0)),
        "robot_type": src.info.get("robot_type"),
        "state_key": state_key,
        "obs_parts": [[k, d] for k, d in src.obs_parts],
        "action_key": action_key,
        "features": {
            "observation.state": {"dtype": "float32", "shape": [state.shape[1]], "names": src.info["features"][state_key].get("names")},
            "action": {"dtype": "float32", "shape": [action.shape[1]], "names": src.info["features"][action_key].get("names")},
            **{k: {"dtype": str(frames.schema.field(k).type), "shape": [1]} for k in frames.column_names if k.startswith("next.")},
        },
        "source_features": src.info["features"],
        "images": [k for k, v in src.info["features"].items() if v.get("dtype") in ("image", "video")],
        "media": media,  # per image feature: where its frames are (images.parquet) and their (C, H, W)
        "episodes": ep_table.num_rows,
        "frames": frames.num_rows,
        "tasks": {str(k): v for k, v in sorted(src.tasks.items())},
        "stats": stats,
        "stats_vs_source": {k: compare_stats(stats[k], meta_stats[k]) if meta_stats[k] else None for k in stats},
        "source_fingerprint": fingerprint(src.data_files + src.meta_files, src.root),
    }
    with atomic_dir(out, force=force) as tmp:
        pq.write_table(frames, tmp / "frames.parquet", row_group_size=65536, use_dictionary=False,  # 3x faster, smaller
                       **PAGE_CHECKSUMS)
        pq.write_table(ep_table, tmp / "episodes.parquet", **PAGE_CHECKSUMS)
        if refs is not None:
            write_refs(refs, tmp / IMAGES_FILE, np.stack([ep_table.column("from_row").to_numpy(),
                                                          ep_table.column("to_row").to_numpy()], 1))
        write_json_atomic(tmp / "manifest.json", manifest)
    return manifest


@dataclass
class ChunkWindows:
    """Expert action chunks: ``actions`` (B, H, A), ``mask`` (B, H) True where step t+h is in the episode."""

    actions: np.ndarray
    mask: np.ndarray


class Store:
    """Read access to a store written by :func:`ingest`."""

    def __init__(self, path: Path):
        self.path = Path(path)
        mpath = self.path / "manifest.json"
        if not mpath.is_file():
            raise EqrlError(self.path, "not an eqrl store: manifest.json is missing (make one with 'eqrl ingest')")
        self.manifest = check_manifest(read_json_object(mpath, "a store manifest (a JSON object)"), mpath)
        need = {"frames.parquet": ("episode_index", "frame_index", "task_index", "observation.state", "action"),
                "episodes.parquet": ("episode_index", "from_row", "to_row", "length")}
        for name, cols in need.items():
            f = self.path / name
            if not f.is_file():
                raise EqrlError(f, "missing from the store")
            md, schema = read_metadata(f)
            missing = [c for c in cols if c not in schema.names]
            if missing:
                raise EqrlError(f, f"not a store table: column {missing[0]!r} is missing{REINGEST}")
            if name == "frames.parquet":
                if md.num_rows != self.manifest["frames"]:
                    raise EqrlError(f, f"holds {md.num_rows} frames, the manifest says {self.manifest['frames']}{REINGEST}")
                check_frames_schema(schema, self.manifest, f)
        ep = read_parquet(self.path / "episodes.parquet", verify=True, hint=REINGEST)  # one row per episode: small
        check_episode_table(ep, self.manifest["frames"], self.manifest, self.path / "episodes.parquet")
        f = self.path / "frames.parquet"  # two integer columns, read whole: cheap beside any later stage
        check_frame_order(read_parquet(f, ["episode_index", "frame_index"], verify=True, hint=REINGEST), ep, f)
        self._episodes = to_polars(ep, self.path / "episodes.parquet", REINGEST)
        self._frames: pl.DataFrame | None = None
        self._state: np.ndarray | None = None
        self._action: np.ndarray | None = None
        self._reader: FrameReader | None = None

    @property
    def fps(self) -> float:
        return float(self.manifest["fps"])

    @property
    def state_dim(self) -> int:
        return int(self.manifest["features"]["observation.state"]["shape"][0])

    @property
    def action_dim(self) -> int:
        return int(self.manifest["features"]["action"]["shape"][0])

    @property
    def fingerprint(self) -> str:
        return self.manifest["source_fingerprint"]

    def stats(self, key: str) -> dict[str, np.ndarray]:
        return {k: np.asarray(v, dtype=np.float64) for k, v in self.manifest["stats"][key].items()}

    @property
    def episodes(self) -> pl.DataFrame:
        """One row per episode (checked at open: row ranges that tile the frames)."""
        return self._episodes

    @property
    def frames(self) -> pl.DataFrame:
        if self._frames is None:
            f = self.path / "frames.parquet"
            self._frames = to_polars(check_frames_table(read_parquet(f, verify=True, hint=REINGEST), f), f, REINGEST)
        return self._frames

    def _matrix(self, col: str) -> np.ndarray:
        f = self.path / "frames.parquet"
        t = read_parquet(f, [col], verify=True, hint=REINGEST).column(col).combine_chunks()
        if t.null_count:
            raise EqrlError(f, f"column {col!r} has {t.null_count} null rows; ingest writes none{REINGEST}")
        x = np.asarray(t.flatten(), dtype=np.float32).reshape(len(t), self.manifest["features"][col]["shape"][0])
        if not np.isfinite(x).all():
            row = int(np.flatnonzero(~np.isfinite(x).all(axis=1))[0])
            raise EqrlError(f, f"column {col!r} has NaN or Inf (first at row {row}); ingest writes finite values{REINGEST}")
        return x

    def states(self) -> np.ndarray:
        """(N, S) float32 states in frame order."""
        if self._state is None:
            self._state = self._matrix("observation.state")
        return self._state

    def actions(self) -> np.ndarray:
        """(N, A) float32 actions in frame order."""
        if self._action is None:
            self._action = self._matrix("action")
        return self._action

    # ---- what a policy takes beside the state: frames and task strings ----------------------------------
    @property
    def media(self) -> dict:
        return self.manifest.get("media", {})

    def check_inputs(self, spec: InputSpec, flag: str = "--sampler", obs_parts: list | None = None) -> None:
        """Refuse, before any work, a policy that needs an image feature or the task string this store lacks, frames
        no resize brings to its size, source videos changed since ingest, or (``obs_parts``: the policy's
        [[feature, dim], ...] laid side by side in an observation row) another split of the observation row."""
        mine = [list(p) for p in self.manifest.get("obs_parts", [])]
        if obs_parts is not None and mine and [list(p) for p in obs_parts] != mine:
            raise EqrlError(flag, f"the policy reads its observation as {_parts(obs_parts)}; store {self.path} holds "
                                  f"{_parts(mine)} (the same total size, another split: re-record or re-ingest)")
        for key, shape in spec.images.items():
            if key not in self.media:
                listed = key in self.manifest.get("images", [])
                why = " (this store predates frame locations; re-run 'eqrl ingest')" if listed else ""
                raise EqrlError(flag, f"the policy needs image feature {key!r}; store {self.path} has "
                                      f"{', '.join(self.media) or 'no image features'}{why}")
            probe = np.zeros((1, *self.media[key]["shape"]), np.uint8)
            if spec.resize:
                fit_frames(probe, shape, key, flag)
            self._frame_reader().check(key)
        if spec.task:
            tasks = {int(k): v for k, v in self.manifest.get("tasks", {}).items() if isinstance(v, str) and v}
            used = set(self.frames["task_index"].unique().to_list())
            lost = sorted(used - set(tasks))
            if not tasks or lost:
                raise EqrlError(flag, f"the policy reads the task string; store {self.path} has none for task index "
                                      f"{lost[0] if lost else 0} (the dataset's meta/tasks lacks it)")

    def tasks_of(self, rows: np.ndarray) -> list[str]:
        """The task string of every row (from its frame's task_index)."""
        names = {int(k): v for k, v in self.manifest.get("tasks", {}).items()}
        ti = self.frames["task_index"].to_numpy()[np.asarray(rows, dtype=np.int64)]
        return [names.get(int(i), "") for i in ti]

    def frames_of(self, key: str, rows: np.ndarray) -> np.ndarray:
        """Decoded frames (B, 3, H, W) uint8 of image feature ``key`` for these rows."""
        return self._frame_reader().read(key, rows)

    def _frame_reader(self) -> FrameReader:
        if self._reader is None:
            ep = self.episodes
            self._reader = FrameReader(self.path, self.manifest, np.stack([ep["from_row"].to_numpy(), ep["to_row"].to_numpy()], 1))
        return self._reader

    def inputs(self, rows: np.ndarray, spec: InputSpec) -> Inputs | None:
        """The policy's inputs beyond the state for these rows (None when it needs none), decoded in batches; every
        distinct row is decoded once."""
        if spec.empty:
            return None
        rows = np.asarray(rows, dtype=np.int64)
        uniq, inv = np.unique(rows, return_inverse=True)
        images = {}
        for key, shape in spec.images.items():
            frames = self.frames_of(key, uniq)
            images[key] = (fit_frames(frames, shape, key, str(self.path)) if spec.resize else frames)[inv]
        return Inputs(images, self.tasks_of(rows) if spec.task else None)

    def episode_end_rows(self) -> np.ndarray:
        """For every frame row, the row index one past its episode's last frame."""
        ep = self.episodes
        lengths = ep["length"].to_numpy()
        return np.repeat(ep["to_row"].to_numpy(), lengths)

    def episode_rows(self, episode_index: int) -> range:
        ep = self.episodes.filter(pl.col("episode_index") == episode_index)
        if ep.height == 0:
            raise EqrlError("--episode", f"episode {episode_index} not in store {self.path}")
        return range(int(ep["from_row"][0]), int(ep["to_row"][0]))

    def chunk_windows(self, rows: np.ndarray, horizon: int) -> ChunkWindows:
        """Expert actions rows t..t+H-1 of the same episode, with the mask False past the episode's end.

        Masked steps repeat the episode's last action (a harmless pad, never scored).
        """
        rows = np.asarray(rows, dtype=np.int64)
        end = self.episode_end_rows()[rows]
        idx = rows[:, None] + np.arange(horizon)[None, :]
        mask = idx < end[:, None]
        idx = np.minimum(idx, end[:, None] - 1)
        return ChunkWindows(actions=self.actions()[idx], mask=mask)


def _parts(parts) -> str:
    return " + ".join(f"{k} ({d})" for k, d in parts)


def open_store(path: Path) -> Store:
    return Store(path)
