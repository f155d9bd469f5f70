"""Ray engines on a local Ray (2 CPUs): identical to the local engine, fault-tolerant, resumable."""

from __future__ import annotations

import json

import polars as pl
import pytest
import torch

from eqrl_offline.data import Store
from eqrl_offline.proxy.score import ScoreConfig, read_scores, score
from eqrl_offline.sampler.flow import FlowConfig, Normalizer, VelocityNet, load_flow_sampler, save_checkpoint

ray = pytest.importorskip("ray")


@pytest.fixture(scope="module")
def ray_local():
    from eqrl_offline.scale.ray_engine import init_ray

    init_ray(None, num_cpus=2)
    yield
    ray.shutdown()


@pytest.fixture(scope="module")
def sampler_dir(store3, tmp_path_factory):
    st = Store(store3)
    d = tmp_path_factory.mktemp("raysmp")
    cfg = FlowConfig(obs_dim=39, action_dim=4, horizon=12, latent="full", hidden=32, layers=1)
    torch.manual_seed(0)
    save_checkpoint(d, cfg, VelocityNet(cfg), Normalizer.from_stats(st.manifest["stats"]["observation.state"],
                                                                    st.manifest["stats"]["action"]))
    return d


CFG = dict(ks=[1, 3], cs=[4, 12], seeds=2, stride=4, batch=16, seed=1)
KEYS = ["row", "K", "C", "seed"]


def _ray_score(store3, sampler_dir, out, **kw):
    from eqrl_offline.scale.ray_engine import score_ray

    st, smp = Store(store3), load_flow_sampler(sampler_dir)
    return score_ray(st, smp, out, ScoreConfig(**CFG), str(store3), str(sampler_dir), workers=2, **kw)


def test_ray_and_local_engines_give_identical_tables(ray_local, store3, sampler_dir, tmp_path):
    score(Store(store3), load_flow_sampler(sampler_dir), tmp_path / "local.parquet", ScoreConfig(**CFG))
    meta = _ray_score(store3, sampler_dir, tmp_path / "ray.parquet")
    a = read_scores(tmp_path / "local.parquet").sort(KEYS)
    b = read_scores(tmp_path / "ray.parquet").sort(KEYS)
    assert meta["shards"] > 2 and meta["rows"] == a.height
    assert a.equals(b)


def test_killed_worker_still_gives_a_complete_duplicate_free_table(ray_local, store3, sampler_dir, tmp_path, monkeypatch):
    monkeypatch.setenv("EQRL_FAULT_SHARD", f"1:{tmp_path / 'died'}")
    _ray_score(store3, sampler_dir, tmp_path / "ray.parquet")
    assert (tmp_path / "died").exists()  # the worker did die once, mid-shard
    score(Store(store3), load_flow_sampler(sampler_dir), tmp_path / "local.parquet", ScoreConfig(**CFG))
    b = read_scores(tmp_path / "ray.parquet")
    assert b.select(KEYS).is_duplicated().sum() == 0
    assert b.sort(KEYS).equals(read_scores(tmp_path / "local.parquet").sort(KEYS))


def test_rerun_skips_finished_shards(ray_local, store3, sampler_dir, tmp_path):
    first = _ray_score(store3, sampler_dir, tmp_path / "ray.parquet")
    parts = sorted((tmp_path / "ray.parquet").glob("part-*.parquet"))
    parts[0].unlink()
    mtimes = {p.name: p.stat().st_mtime_ns for p in parts[1:]}
    again = _ray_score(store3, sampler_dir, tmp_path / "ray.parquet")
    assert first["shards_run"] == first["shards"] and again["shards_run"] == 1
    assert all((tmp_path / "ray.parquet" / n).stat().st_mtime_ns == t for n, t in mtimes.items())
    assert read_scores(tmp_path / "ray.parquet").height == first["rows"]


def test_eval_ray_summary_equals_local(ray_local, tmp_path):
    from eqrl_offline.sim.evaluate import MethodSpec, eval_seeds, evaluate, summarize

    d = tmp_path / "smp"
    d.mkdir()
    cfg = FlowConfig(obs_dim=39, action_dim=4, horizon=16, latent="full", hidden=16, layers=1)
    torch.manual_seed(0)
    save_checkpoint(d, cfg, VelocityNet(cfg), Normalizer.from_stats({"mean": [0.0] * 39, "std": [1.0] * 39},
                                                                    {"mean": [0.0] * 4, "std": [0.5] * 4}))
    specs = [MethodSpec("fixed:2,8", 2, 8)]
    eps = eval_seeds(4)
    kw = dict(max_steps=40, batch_envs=2, log_steps=False)
    local, _ = evaluate("peg-insert-side-v3", str(d), specs, eps, workers=1, **kw)
    viaray, _ = evaluate("peg-insert-side-v3", str(d), specs, eps, workers=2, engine="ray", **kw)
    strip = lambda s: {k: v for k, v in s.items() if k not in ("inference_s", "time_s")}  # noqa: E731  (wall times)
    a, b = summarize(local["fixed:2,8"], 80.0), summarize(viaray["fixed:2,8"], 80.0)
    assert json.dumps(strip(a), sort_keys=True) == json.dumps(strip(b), sort_keys=True)
    assert [q["K"] for r in local["fixed:2,8"] for q in r.queries] == [q["K"] for r in viaray["fixed:2,8"] for q in r.queries]
    assert pl.Series([r.length for r in local["fixed:2,8"]]).to_list() == [r.length for r in viaray["fixed:2,8"]]
