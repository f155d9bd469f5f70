"""Camera frames of a store: where each frame's image is (``images.parquet``), and their decoding in batches.

At ingest every image feature gets, per frame, its location: for a ``video`` feature the video file (relative to the
source root) and the timestamp in that file (v3.0: the episode's ``from_timestamp`` + the frame's timestamp; v2.1: the
frame's timestamp in the episode's own file); for an embedded ``image`` feature the encoded bytes themselves. Reading
decodes whole episodes at once through LeRobot's own decoder (``decode_video_frames``, pyav here) or PIL, and keeps the
last decoded episodes in memory, so the offline MDP's slots, which walk through episodes, decode each one once.
"""

from __future__ import annotations

import io
from collections import OrderedDict
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from eqrl_offline.data.lerobot_io import _read_parquet
from eqrl_offline.errors import EqrlError

IMAGES_FILE = "images.parquet"
VIDEO_TOLERANCE_S = 1e-4  # LeRobotDataset's default tolerance_s
CACHE_BYTES = 1 << 30  # decoded frames kept in memory


def _video_episode_meta(root: Path, key: str) -> dict[int, tuple[int, int, float]]:
    """v3.0: episode -> (chunk_index, file_index, from_timestamp) of ``key``'s video, from meta/episodes."""
    cols = [f"videos/{key}/chunk_index", f"videos/{key}/file_index", f"videos/{key}/from_timestamp"]
    out = {}
    for f in sorted((root / "meta" / "episodes").glob("chunk-*/file-*.parquet")):
        t = _read_parquet(f, ["episode_index", *cols]).to_pydict()  # names a missing column or a corrupt file
        for e, c, i, ts in zip(t["episode_index"], *(t[c] for c in cols), strict=True):
            out[int(e)] = (int(c), int(i), float(ts))
    return out


def image_refs(root: Path, info: dict, media: dict[str, str], frames: pa.Table) -> tuple[pa.Table | None, dict]:
    """The ``images.parquet`` table (row-aligned with ``frames``) and the manifest's ``media`` entry per feature.

    ``frames`` holds the index columns and, for embedded features, their bytes (``lerobot_io.read_frames``)."""
    if not media:
        return None, {}
    version = info["codebase_version"]
    ep = frames.column("episode_index").to_numpy()
    ts = frames.column("timestamp").to_numpy().astype(np.float64)
    cols, meta = {}, {}
    for key, dtype in media.items():
        h, w, c = _hwc(info["features"][key], key, root)
        entry = {"storage": "embedded" if dtype == "image" else "video", "shape": [c, h, w]}
        if dtype == "image":
            cols[f"{key}@bytes"] = frames.column(key).combine_chunks()
        else:
            template = info.get("video_path")
            if not isinstance(template, str):
                raise EqrlError(root / "meta" / "info.json", f"feature {key!r} is a video but 'video_path' is {template!r}")
            if version == "v3.0":
                per_ep = _video_episode_meta(root, key)
                lost = sorted(set(np.unique(ep).tolist()) - set(per_ep))
                if lost:
                    raise EqrlError(root / "meta" / "episodes", f"episode {lost[0]} has no video entry for {key!r}")
                files = {e: template.format(video_key=key, chunk_index=c_, file_index=i_) for e, (c_, i_, _) in per_ep.items()}
                offset = np.array([per_ep[int(e)][2] for e in ep])
            else:
                size = int(info.get("chunks_size", 1000))
                files = {int(e): template.format(video_key=key, episode_chunk=int(e) // size, episode_index=int(e))
                         for e in np.unique(ep)}
                offset = np.zeros(len(ep))
            paths = [files[int(e)] for e in ep]
            for rel in sorted(set(paths)):
                if not (root / rel).is_file():
                    raise EqrlError(root / rel, f"missing; the video of {key!r} (from info.json's video_path)")
            cols[f"{key}@file"] = pa.array(paths, pa.string())
            cols[f"{key}@ts"] = pa.array(offset + ts, pa.float64())
            entry["files"] = {rel: (root / rel).stat().st_size for rel in sorted(set(paths))}
        meta[key] = entry
    return pa.table(cols), meta


def _hwc(spec: dict, key: str, root: Path) -> tuple[int, int, int]:
    shape = spec.get("shape")
    names = spec.get("names") or ["height", "width", "channels"]
    if not isinstance(shape, list) or len(shape) != 3 or not all(isinstance(v, int) and v > 0 for v in shape):
        raise EqrlError(root / "meta" / "info.json", f"feature {key!r} has shape {shape}; expected [height, width, channels]")
    if list(names)[:1] == ["channels"]:  # some datasets declare (C, H, W)
        return shape[1], shape[2], shape[0]
    return shape[0], shape[1], shape[2]


def write_refs(table: pa.Table, path: Path, bounds: np.ndarray) -> None:
    """``images.parquet`` with one row group per episode, so a reader reads one episode's frames (or bytes) alone."""
    with pq.ParquetWriter(path, table.schema) as w:
        for a, b in bounds:
            w.write_table(table.slice(int(a), int(b - a)), row_group_size=max(int(b - a), 1))


class FrameReader:
    """Decoded frames (B, 3, H, W) uint8 of a store's image features for any rows, decoded an episode at a time."""

    def __init__(self, store_path: Path, manifest: dict, bounds: np.ndarray):
        self.path = Path(store_path)
        self.media: dict = manifest.get("media", {})
        self.source = Path(manifest.get("source", ""))
        self.bounds = np.asarray(bounds)  # (E, 2) [from_row, to_row) per episode, in row order
        self._file: pq.ParquetFile | None = None
        self._cache: OrderedDict[tuple[str, int], np.ndarray] = OrderedDict()
        self._bytes = 0
        self._checked: set[str] = set()

    def _refs(self) -> pq.ParquetFile:
        """The frame locations, opened (footer only), checked against the store: one row per frame, one row group per
        episode."""
        if self._file is None:
            f = self.path / IMAGES_FILE
            if not f.is_file():
                raise EqrlError(f, "missing: this store was ingested without frame locations; re-run 'eqrl ingest'")
            try:
                pf = pq.ParquetFile(f)
            except (pa.ArrowInvalid, OSError) as e:
                raise EqrlError(f, f"corrupt or truncated parquet file ({str(e).splitlines()[0][:100]}); re-run 'eqrl ingest'") from None
            frames = int(self.bounds[-1, 1]) if len(self.bounds) else 0
            if pf.metadata.num_rows != frames or pf.metadata.num_row_groups != len(self.bounds):
                raise EqrlError(f, f"holds {pf.metadata.num_rows} frames in {pf.metadata.num_row_groups} row groups; the "
                                   f"store has {frames} in {len(self.bounds)} episodes; re-run 'eqrl ingest'")
            self._file = pf
        return self._file

    def check(self, key: str) -> None:
        """Before any work: the feature's locations are in the store and its source videos are as ingest saw them."""
        if key not in self.media:
            raise EqrlError(self.path, f"has no image feature {key!r}; it has {', '.join(self.media) or 'none'}")
        names = self._refs().schema_arrow.names
        cols = [f"{key}@bytes"] if self.media[key]["storage"] == "embedded" else [f"{key}@file", f"{key}@ts"]
        lost = [c for c in cols if c not in names]
        if lost:
            raise EqrlError(self.path / IMAGES_FILE, f"column {lost[0]!r} missing; re-run 'eqrl ingest'")
        if self.media[key]["storage"] == "video":
            self._check_files(key)

    def _check_files(self, key: str) -> None:
        """The source videos are still there, of the size ingest saw (so the timestamps still point at these frames)."""
        if key in self._checked:
            return
        for rel, size in self.media[key].get("files", {}).items():
            f = self.source / rel
            if not f.is_file():
                raise EqrlError(f, f"missing: the frames of {key!r} are read from the source dataset's videos")
            if f.stat().st_size != size:
                raise EqrlError(f, f"changed since ingest ({f.stat().st_size} bytes, {size} then); re-run 'eqrl ingest'")
        self._checked.add(key)

    def read(self, key: str, rows: np.ndarray) -> np.ndarray:
        if key not in self.media:
            raise EqrlError(self.path, f"has no image feature {key!r}; it has {', '.join(self.media) or 'none'}")
        rows = np.asarray(rows, dtype=np.int64)
        c, h, w = self.media[key]["shape"]
        out = np.empty((len(rows), c, h, w), np.uint8)
        eps = np.searchsorted(self.bounds[:, 0], rows, side="right") - 1
        for e in np.unique(eps):
            frames = self._episode(key, int(e))
            sel = np.flatnonzero(eps == e)
            out[sel] = frames[rows[sel] - self.bounds[e, 0]]
        return out

    def _episode(self, key: str, e: int) -> np.ndarray:
        hit = self._cache.get((key, e))
        if hit is not None:
            self._cache.move_to_end((key, e))
            return hit
        self.check(key)
        embedded = self.media[key]["storage"] == "embedded"
        cols = [f"{key}@bytes"] if embedded else [f"{key}@file", f"{key}@ts"]
        try:
            t = self._refs().read_row_group(e, columns=cols)
        except (pa.ArrowInvalid, OSError) as err:
            raise EqrlError(self.path / IMAGES_FILE, f"corrupt ({str(err).splitlines()[0][:100]}); re-run 'eqrl ingest'") from None
        if embedded:
            frames = _decode_images(t.column(f"{key}@bytes").to_pylist(), key, self.path / IMAGES_FILE,
                                    tuple(self.media[key]["shape"]))
        else:
            frames = self._decode_video(key, t)
        self._cache[(key, e)] = frames
        self._bytes += frames.nbytes
        while self._bytes > CACHE_BYTES and len(self._cache) > 1:
            _, old = self._cache.popitem(last=False)
            self._bytes -= old.nbytes
        return frames

    def _decode_video(self, key: str, t: pa.Table) -> np.ndarray:
        from lerobot.datasets.video_utils import decode_video_frames

        files = t.column(f"{key}@file").to_pylist()
        ts = t.column(f"{key}@ts").to_numpy()
        want = tuple(self.media[key]["shape"])
        frames = np.empty((len(files), *want), np.uint8)
        for rel in dict.fromkeys(files):  # an episode lies in one file (v2.1 and v3.0 alike); kept general
            sel = np.flatnonzero(pc.equal(t.column(f"{key}@file"), rel).to_numpy(zero_copy_only=False))
            try:
                x = decode_video_frames(self.source / rel, ts[sel].tolist(), VIDEO_TOLERANCE_S, backend="pyav",
                                        return_uint8=True)
            except Exception as e:  # noqa: BLE001 - the decoders raise several types for a bad file or timestamp
                raise EqrlError(self.source / rel, f"could not decode {key!r} ({type(e).__name__}: {str(e).splitlines()[0][:120]})") from None
            if tuple(x.shape) != (len(sel), *want):
                raise EqrlError(self.source / rel, f"{key!r} decodes to {tuple(x.shape[1:])} (CxHxW); info.json says {want}")
            frames[sel] = x.numpy()
        return frames


def _decode_images(blobs: list[bytes], key: str, where: Path, shape: tuple[int, int, int]) -> np.ndarray:
    from PIL import Image

    out = np.empty((len(blobs), *shape), np.uint8)
    for i, b in enumerate(blobs):
        try:
            x = np.asarray(Image.open(io.BytesIO(b)).convert("RGB")).transpose(2, 0, 1)
        except Exception as e:  # noqa: BLE001 - PIL raises several types for a damaged image
            raise EqrlError(where, f"an embedded {key!r} image does not decode ({type(e).__name__}: {e})") from None
        if x.shape != shape:
            raise EqrlError(where, f"an embedded {key!r} image is {x.shape} (CxHxW); info.json says {shape}")
        out[i] = x
    return out
