"""``eqrl score``: chunk error at every (K, C) against the expert's actions, streamed to parquet.

For every query state (every ``stride``-th frame), every K of the grid and every latent draw, ONE chunk is
generated and every prefix C is scored from it (:func:`prefix_metrics`): the cost per state and draw is
Σ_K K NFE, not |C|·Σ_K K. States and draws are batched together into one sampler call per K.
"""

from __future__ import annotations

import contextlib
import json
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from eqrl_offline.data.store import Store
from eqrl_offline.errors import EqrlError
from eqrl_offline.fsutil import atomic_file, check_out, clean_stale, write_json_atomic
from eqrl_offline.proxy.metrics import discrete_mismatch, drift_after_prefix, per_step_error, prefix_metrics
from eqrl_offline.ranges import parse_int_set

METRIC_DOC = {
    "mse": "mean over valid steps h<C of e_h = mean_a ((pred-expert)/std_a)^2 over continuous dims",
    "sum": "sum over valid steps h<C of e_h",
    "last": "e_h at the last valid step of the prefix",
    "n_valid": "valid (in-episode) steps in the prefix",
    "truncated": "the prefix runs past the episode's end (n_valid < C)",
    "disc_mismatch": "mean over valid steps of sign mismatches on discrete dims around their midrange",
    "drift": "mean_a (sum over valid h<C of (pred-expert)/std_a)^2: open-loop state drift after the prefix",
}


def parse_grid(text: str, flag: str) -> list[int]:
    """A (K or C) grid in the one integer-set grammar (``eqrl_offline/ranges.py``): ``1:15``, ``5:40:5``, ``1,2,5``."""
    return parse_int_set(text, flag, min_value=1)


def check_grid(ks: list[int], cs: list[int], horizon: int) -> None:
    if min(ks) < 1:
        raise EqrlError("--k", f"K must be >= 1, got {min(ks)}")
    if min(cs) < 1:
        raise EqrlError("--c", f"C must be >= 1, got {min(cs)}")
    if max(cs) > horizon:
        raise EqrlError("--c", f"C = {max(cs)} exceeds the sampler's horizon H = {horizon}")


@dataclass
class ScoreConfig:
    ks: list[int]
    cs: list[int]
    seeds: int = 4
    stride: int = 10
    latent: str = "gaussian"  # gaussian | zero | adaptor:DIR
    batch: int = 256
    discrete_dims: tuple[int, ...] = ()
    seed: int = 0


def query_rows(store: Store, stride: int) -> np.ndarray:
    """Rows of frames with frame_index % stride == 0."""
    fi = store.frames["frame_index"].to_numpy()
    return np.flatnonzero(fi % stride == 0)


class LatentSource:
    """w for (rows, draws): Gaussian from a generator keyed on (seed, row, draw), zero, or an adaptor's mode.

    For ``adaptor:DIR`` the caller loads the adaptor (``eqrl.policy.latent_policy``) and passes it as ``policy``:
    the proxy sits below the method in the import order."""

    def __init__(self, mode: str, sampler, seed: int, states: np.ndarray, policy=None):
        self.mode, self.sampler, self.seed = mode, sampler, seed
        self.adaptor = policy
        if mode.startswith("adaptor:"):
            if policy is None:
                raise EqrlError("--latent", f"{mode!r}: the adaptor was not loaded (pass policy=)")
        elif mode not in ("gaussian", "zero"):
            raise EqrlError("--latent", f"{mode!r} is not gaussian, zero or adaptor:DIR")
        self.states = states

    def draw(self, rows: np.ndarray, draws: int) -> np.ndarray:
        shape = self.sampler.latent_shape
        if self.mode == "zero":
            return np.zeros((len(rows), draws, *shape), dtype=np.float32)
        if self.adaptor is not None:
            w = self.adaptor.latent_mode(self.states[rows])
            return np.repeat(w[:, None], draws, axis=1).astype(np.float32)
        out = np.empty((len(rows), draws, *shape), dtype=np.float32)
        for i, r in enumerate(rows):
            out[i] = np.random.default_rng([self.seed, int(r)]).standard_normal((draws, *shape))
        return out


def score_block(sampler, store: Store, rows: np.ndarray, w: np.ndarray, ks: list[int], cs: list[int],
                continuous: np.ndarray, discrete: np.ndarray) -> dict[str, np.ndarray]:
    """Score ``rows`` x draws at every K (one sampler call per K) and every prefix C. Returns flat columns."""
    b, s = w.shape[:2]
    states = np.repeat(store.states()[rows], s, axis=0)
    inputs = store.inputs(np.repeat(rows, s), sampler.input_spec)  # frames and task strings, when the policy takes them
    win = store.chunk_windows(np.repeat(rows, s), sampler.horizon)
    std = store.stats("action")["std"].clip(1e-6)
    mids = 0.5 * (store.stats("action")["min"] + store.stats("action")["max"])
    flat_w = w.reshape(b * s, *w.shape[2:])
    cols: dict[str, list[np.ndarray]] = {k: [] for k in ("row", "K", "C", "seed", "mse", "sum", "last", "n_valid",
                                                         "disc_mismatch", "drift")}
    for k in ks:
        pred = sampler.sample(states, flat_w, k, inputs)
        err = per_step_error(pred, win.actions, std, continuous)
        m = prefix_metrics(err, win.mask, cs)
        dm = prefix_metrics(discrete_mismatch(pred, win.actions, mids, discrete), win.mask, cs)["mse"]
        n = b * s
        cols["row"].append(np.repeat(np.repeat(rows, s), len(cs)))
        cols["K"].append(np.full(n * len(cs), k))
        cols["C"].append(np.tile(np.asarray(cs), n))
        cols["seed"].append(np.repeat(np.tile(np.arange(s), b), len(cs)))
        for name in ("mse", "sum", "last", "n_valid"):
            cols[name].append(m[name].reshape(-1))
        cols["disc_mismatch"].append(np.nan_to_num(dm.reshape(-1)))
        cols["drift"].append(drift_after_prefix(pred, win.actions, win.mask, std, continuous, cs).reshape(-1))
    return {k: np.concatenate(v) for k, v in cols.items()}


def _to_table(cols: dict[str, np.ndarray], store: Store) -> pa.Table:
    frames = store.frames
    ep = frames["episode_index"].to_numpy()[cols["row"]]
    fi = frames["frame_index"].to_numpy()[cols["row"]]
    return pa.table({
        "episode_index": pa.array(ep, pa.int64()),
        "frame_index": pa.array(fi, pa.int64()),
        "row": pa.array(cols["row"], pa.int64()),
        "K": pa.array(cols["K"], pa.int32()),
        "C": pa.array(cols["C"], pa.int32()),
        "seed": pa.array(cols["seed"], pa.int32()),
        "mse": pa.array(cols["mse"], pa.float32()),
        "sum": pa.array(cols["sum"], pa.float32()),
        "last": pa.array(cols["last"], pa.float32()),
        "n_valid": pa.array(cols["n_valid"], pa.int32()),
        "truncated": pa.array(cols["n_valid"] < cols["C"]),
        "disc_mismatch": pa.array(cols["disc_mismatch"], pa.float32()),
        "drift": pa.array(cols["drift"], pa.float32()),
    })


def validate_inputs(store: Store, sampler, cfg: ScoreConfig) -> None:
    """Refuse a bad grid, a sampler of another action/state size, or bad counts, before any work."""
    check_grid(cfg.ks, cfg.cs, sampler.horizon)
    if sampler.action_dim != store.action_dim:
        raise EqrlError("--sampler", f"sampler {sampler.sampler_id} has action dim {sampler.action_dim}, store {store.path} has {store.action_dim}")
    if sampler.obs_dim != store.state_dim:
        raise EqrlError("--sampler", f"sampler {sampler.sampler_id} has state dim {sampler.obs_dim}, store {store.path} has {store.state_dim}")
    store.check_inputs(sampler.input_spec, obs_parts=getattr(sampler, "obs_parts", None))
    if cfg.seeds < 1 or cfg.stride < 1 or cfg.batch < 1:
        raise EqrlError("--seeds/--stride/--batch", "each must be >= 1")
    if any(d < 0 or d >= store.action_dim for d in cfg.discrete_dims):
        raise EqrlError("--discrete", f"dims {list(cfg.discrete_dims)} out of range for action dim {store.action_dim}")


def score(store: Store, sampler, out: Path, cfg: ScoreConfig, on_block: Callable[[int, int], None] | None = None,
          policy=None, force: bool = True) -> dict:
    """Write ``out`` (scores.parquet, streamed in row groups) and ``out``'s ``.meta.json`` twin; ``policy`` is the
    adaptor of ``--latent adaptor:DIR``. ``force`` False refuses an existing ``out`` (checked before any work)."""
    validate_inputs(store, sampler, cfg)
    discrete = np.asarray(sorted(cfg.discrete_dims), dtype=np.int64)
    continuous = np.asarray([d for d in range(store.action_dim) if d not in set(discrete.tolist())], dtype=np.int64)
    rows = query_rows(store, cfg.stride)
    latents = LatentSource(cfg.latent, sampler, cfg.seed, store.states(), policy)
    per_block = max(1, cfg.batch // cfg.seeds)
    out = Path(out)
    check_out(out, force, kind="file")
    if out.is_dir():
        raise EqrlError(out, "is a folder (a ray scores folder?); give a .parquet file path or remove it")
    out.parent.mkdir(parents=True, exist_ok=True)
    clean_stale(out)
    nfe0 = sampler.nfe
    t0 = time.perf_counter()
    n_rows = 0
    with atomic_file(out, force=force) as tmp:  # a disk-full or permission fault comes out naming ``out``
        writer = None
        try:
            for start in range(0, len(rows), per_block):
                block = rows[start:start + per_block]
                cols = score_block(sampler, store, block, latents.draw(block, cfg.seeds), cfg.ks, cfg.cs, continuous,
                                   discrete)
                table = _to_table(cols, store)
                if writer is None:
                    writer = pq.ParquetWriter(tmp, table.schema)
                writer.write_table(table)
                n_rows += table.num_rows
                if on_block is not None:
                    on_block(min(start + per_block, len(rows)), len(rows))
        except BaseException:
            if writer is not None:
                with contextlib.suppress(Exception):  # closing may fail too (a full disk): the first error counts
                    writer.close()
            raise
        writer.close()
    seconds = time.perf_counter() - t0
    meta = {
        "grid": {"K": cfg.ks, "C": cfg.cs}, "config": asdict(cfg), "metrics": METRIC_DOC,
        "sampler_id": sampler.sampler_id, "horizon": sampler.horizon, "store": str(store.path),
        "store_fingerprint": store.fingerprint, "query_states": int(len(rows)), "rows": n_rows,
        "nfe": int(sampler.nfe - nfe0), "seconds": seconds,
        "chunks_per_s": len(rows) * cfg.seeds * len(cfg.ks) / max(seconds, 1e-9),
        "continuous_dims": continuous.tolist(), "discrete_dims": discrete.tolist(),
    }
    write_json_atomic(meta_path(out), meta)
    return meta


def meta_path(scores: Path) -> Path:
    """``scores.parquet`` -> ``scores.meta.json`` beside it (for a ray folder too)."""
    scores = Path(scores)
    return scores.with_name(scores.name.removesuffix(".parquet") + ".meta.json")


def read_meta(scores: Path) -> dict:
    p = meta_path(scores)
    if not p.is_file():
        raise EqrlError(p, "missing; scores come with a .meta.json twin written by 'eqrl score'")
    return json.loads(p.read_text())


def read_scores(path: Path):
    """A scores table from the local engine (one file) or the ray engine (a folder of part files), row-sorted."""
    import polars as pl

    path = Path(path)
    if path.is_dir():
        parts = sorted(path.glob("part-*.parquet"))
        if not parts:
            raise EqrlError(path, "no part-*.parquet files in this scores folder")
        return pl.concat([pl.read_parquet(p) for p in parts])
    if not path.is_file():
        raise EqrlError(path, "no such scores file")
    return pl.read_parquet(path)
