"""Ray engines for ``eqrl score`` and ``eqrl eval --sim`` (``--engine ray``, ``--address`` for a cluster).

Score: the query states are cut into shards of whole sampler blocks (the same blocks the local engine
uses, so every sampler call sees the same batch and the numbers are identical). Shards go to a pool of stateful
actors (``ray.util.ActorPool``), so the store and the sampler load once per worker; the actors' start-up is timed
apart from the scoring (``startup_seconds``), as the local engine's chunks/s leaves out its own loading. Each shard
is written as ``<out>/part-XXXXX.parquet`` through a temporary sibling and a rename; a re-run skips the
parts that exist, and a failed or killed worker's shard is retried by Ray (``max_restarts`` /
``max_task_retries``) and rewritten whole, so the table ends complete and duplicate-free.

Eval: whole waves of envs (the local engine's unit) fan out to Ray tasks; the summary equals the local one.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from eqrl_offline.errors import EqrlError
from eqrl_offline.fsutil import write_json_atomic

FAULT_ENV = "EQRL_FAULT_SHARD"  # tests: "SHARD:MARKER" makes a worker die once mid-shard


def init_ray(address: str | None, num_cpus: int | None = None) -> None:
    import ray

    if ray.is_initialized():
        return
    kwargs = {"include_dashboard": False, "log_to_driver": False, "configure_logging": False}
    if address:
        ray.init(address=address, **kwargs)
    else:
        ray.init(num_cpus=num_cpus, **kwargs)


def run_env() -> dict[str, str]:
    """What every actor and task must see of this run, whatever the cluster's own environment: whether it trusts a
    policy folder's code, its numerics (oneMKL's branch), and the test hook for a failing shard."""
    from eqrl_offline.sampler.policy_folder import TRUST_ENV, trust_remote_code

    env = {TRUST_ENV: "1" if trust_remote_code() else "0", "EQRL_NUMERICS": os.environ.get("EQRL_NUMERICS", "fast"),
           "MKL_CBWR": os.environ.get("MKL_CBWR", "AUTO")}
    if FAULT_ENV in os.environ:
        env[FAULT_ENV] = os.environ[FAULT_ENV]
    return env


def shard_rows(rows: np.ndarray, per_block: int, blocks_per_shard: int) -> list[list[int]]:
    """Whole sampler blocks of ``per_block`` query rows, ``blocks_per_shard`` blocks to a shard."""
    size = per_block * blocks_per_shard
    return [rows[i:i + size].tolist() for i in range(0, len(rows), size)]


class ScoreActor:
    """Loads the store and sampler once; scores one shard per call and writes its part file atomically."""

    def __init__(self, store: str, sampler: str, cfg: dict, out_dir: str, device: str = "cpu", threads: int = 1,
                 raw_units: bool = False):
        import torch

        from eqrl_offline.data.store import Store
        from eqrl_offline.eqrl.policy import latent_policy
        from eqrl_offline.proxy.score import LatentSource, ScoreConfig
        from eqrl_offline.sampler import load_sampler

        torch.set_num_threads(threads)
        self.store = Store(store)
        self.sampler = load_sampler(sampler, device=device, raw_units=raw_units)
        self.cfg = ScoreConfig(**cfg)
        self.out_dir = Path(out_dir)
        self.latents = LatentSource(self.cfg.latent, self.sampler, self.cfg.seed, self.store.states(),
                                    latent_policy(self.cfg.latent, self.sampler))
        discrete = set(self.cfg.discrete_dims)
        self.discrete = np.asarray(sorted(discrete), dtype=np.int64)
        self.continuous = np.asarray([d for d in range(self.store.action_dim) if d not in discrete], dtype=np.int64)

    def ready(self) -> bool:
        return True

    def score_shard(self, shard: int, rows: list[int]) -> tuple[int, int]:
        """Score one shard (whole sampler blocks) into ``part-XXXXX.parquet``; returns (shard, rows written)."""
        out = self({"shard": [shard], "rows": [rows]})
        return int(out["shard"][0]), int(out["rows"][0])

    def __call__(self, batch: dict) -> dict:
        from eqrl_offline.proxy.score import _to_table, score_block

        shards, written = [], []
        for shard, rows in zip(batch["shard"], batch["rows"], strict=True):
            shard = int(shard)
            part = self.out_dir / f"part-{shard:05d}.parquet"
            if not part.exists():
                rows = np.asarray(rows, dtype=np.int64)
                per_block = max(1, self.cfg.batch // self.cfg.seeds)
                tables = []
                for start in range(0, len(rows), per_block):
                    block = rows[start:start + per_block]
                    cols = score_block(self.sampler, self.store, block, self.latents.draw(block, self.cfg.seeds),
                                       self.cfg.ks, self.cfg.cs, self.continuous, self.discrete)
                    tables.append(_to_table(cols, self.store))
                    _maybe_die(shard)
                tmp = part.with_name(f".{part.name}.tmp-{os.getpid()}")
                pq.write_table(pa.concat_tables(tables), tmp)
                tmp.replace(part)
            shards.append(shard)
            written.append(pq.read_metadata(part).num_rows)
        return {"shard": np.asarray(shards), "rows": np.asarray(written)}


def _maybe_die(shard: int) -> None:
    spec = os.environ.get(FAULT_ENV)
    if not spec:
        return
    target, marker = spec.split(":", 1)
    if int(target) == shard and not Path(marker).exists():
        Path(marker).write_text("died once")
        os._exit(1)  # a killed worker, mid-shard


RUN_FILE = "_run.json"


def _run_identity(store, sampler, cfg, blocks_per_shard: int, device: str) -> dict:
    """What a part file depends on: a re-run reuses finished parts only when all of it matches (the adaptor's weights
    too, for ``--latent adaptor:DIR``)."""
    from eqrl_offline.eqrl.policy_io import adaptor_digest

    latent = adaptor_digest(cfg.latent.split(":", 1)[1]) if cfg.latent.startswith("adaptor:") else None
    return {"config": asdict(cfg), "sampler_id": sampler.sampler_id, "store_fingerprint": store.fingerprint,
            "blocks_per_shard": blocks_per_shard, "device": device, "latent_adaptor": latent}


def prepare_out(out: Path, identity: dict, force: bool) -> None:
    """A new folder, or one left by an interrupted run of the same grid, store, sampler and seed (resumed). Any
    other folder is refused, or emptied first with ``force``."""
    import shutil

    out = Path(out)
    if out.exists() and not out.is_dir():
        raise EqrlError(out, "exists as a file; the ray engine writes a folder of part files (pass --force to replace it)"
                        if not force else "exists as a file; remove it, the ray engine writes a folder")
    if out.is_dir() and any(out.iterdir()):
        run = out / RUN_FILE
        try:
            same = run.is_file() and json.loads(run.read_text()) == json.loads(json.dumps(identity))
        except (json.JSONDecodeError, UnicodeDecodeError):
            same = False
        if not same:
            if not force:
                raise EqrlError(out, "holds scores of another grid, store, sampler or seed (or not a scores folder); "
                                     "pass --force to start over")
            shutil.rmtree(out)
    out.mkdir(parents=True, exist_ok=True)
    write_json_atomic(out / RUN_FILE, identity)


def score_ray(store, sampler, out: Path, cfg, store_path: str, sampler_path: str, address: str | None = None,
              workers: int = 2, num_cpus_per_actor: float = 1.0, num_gpus_per_actor: float = 0.0,
              blocks_per_shard: int = 2, device: str = "cpu", force: bool = False, raw_units: bool = False) -> dict:
    """Score on a pool of Ray actors; ``out`` becomes a folder of part files (identical rows to the local engine)."""
    import ray

    from eqrl_offline.proxy.score import METRIC_DOC, meta_path, query_rows, read_meta, validate_inputs

    validate_inputs(store, sampler, cfg)
    out = Path(out)
    prepare_out(out, _run_identity(store, sampler, cfg, blocks_per_shard, device), force)
    rows = query_rows(store, cfg.stride)
    per_block = max(1, cfg.batch // cfg.seeds)
    shards = shard_rows(rows, per_block, blocks_per_shard)
    todo = [{"shard": i, "rows": r} for i, r in enumerate(shards) if not (out / f"part-{i:05d}.parquet").exists()]
    if not todo and meta_path(out).is_file():
        return read_meta(out)  # complete already: its meta (and its throughput) stay as measured
    init_ray(address, num_cpus=workers)
    t_start = time.perf_counter()
    startup = 0.0
    if todo:
        from ray.util import ActorPool

        remote = ray.remote(ScoreActor).options(num_cpus=num_cpus_per_actor, num_gpus=num_gpus_per_actor, max_restarts=3,
                                                max_task_retries=3, runtime_env={"env_vars": run_env()})
        kwargs = {"store": store_path, "sampler": sampler_path, "cfg": asdict(cfg), "out_dir": str(out), "device": device,
                  "raw_units": raw_units}
        actors = [remote.remote(**kwargs) for _ in range(min(workers, len(todo)))]
        ray.get([a.ready.remote() for a in actors])  # start-up (imports, store and sampler load) timed apart
        startup = time.perf_counter() - t_start
        t0 = time.perf_counter()
        pool = ActorPool(actors)
        done = {shard for shard, _ in pool.map_unordered(lambda a, t: a.score_shard.remote(t["shard"], t["rows"]), todo)}
        seconds = time.perf_counter() - t0
        for a in actors:
            ray.kill(a)
        missing = {t["shard"] for t in todo} - done
        if missing:
            raise EqrlError(out, f"shards {sorted(missing)[:5]} did not finish")
    else:
        seconds = 0.0
    chunks_run = sum(len(t["rows"]) for t in todo) * cfg.seeds * len(cfg.ks)  # throughput of what ran this time
    n_rows = sum(pq.read_metadata(p).num_rows for p in sorted(out.glob("part-*.parquet")))
    meta = {"grid": {"K": cfg.ks, "C": cfg.cs}, "config": asdict(cfg), "metrics": METRIC_DOC, "sampler_id": sampler.sampler_id,
            "horizon": sampler.horizon, "store": str(store.path), "store_fingerprint": store.fingerprint,
            "query_states": int(len(rows)), "rows": n_rows, "nfe": int(len(rows) * cfg.seeds * sum(cfg.ks)), "seconds": seconds,
            "startup_seconds": startup, "chunks_per_s": chunks_run / seconds if seconds > 0 else None,
            "chunks_per_s_with_startup": chunks_run / (seconds + startup) if seconds > 0 else None,
            "engine": "ray", "shards": len(shards),
            "shards_run": len(todo), "continuous_dims": [d for d in range(store.action_dim) if d not in cfg.discrete_dims],
            "discrete_dims": sorted(cfg.discrete_dims)}
    write_json_atomic(meta_path(out), meta)
    return meta


def eval_ray(spec, on_done=None, address: str | None = None) -> tuple[dict, dict]:
    """The Ray engine of ``eqrl eval``: the spec's waves fan out to Ray tasks (``spec.workers`` CPUs on a local Ray);
    returns ``({method: [EpisodeResult]}, info)`` like ``sim.evaluate.evaluate_local``."""
    import ray

    from eqrl_offline.sim.evaluate import EvalJob, prepare, run_job

    spec, info = prepare(spec)
    latency = (info["latency_s_intercept"], info["latency_s_per_nfe"])
    init_ray(address, num_cpus=spec.workers)

    @ray.remote(num_cpus=1, max_retries=3)
    def run_wave(job):
        return run_job(job)

    task = run_wave.options(runtime_env={"env_vars": run_env()})
    outs = ray.get([task.remote(EvalJob(spec, [w], latency)) for w in spec.waves])
    merged: dict = {m.name: [] for m in spec.methods}
    for o in outs:
        for name, res in o.items():
            merged[name].extend(res)
    for name in merged:
        merged[name].sort(key=lambda r: r.episode)
        for r in merged[name]:
            if on_done is not None:
                on_done(name, r)
    info["episodes_finished"] = {n: len(r) for n, r in merged.items()}
    return merged, info
