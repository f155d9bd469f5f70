"""Ray engines on a local Ray (2 CPUs): identical to the local engine, fault-tolerant, resumable."""

from __future__ import annotations

import json

import numpy as np
import polars as pl
import pytest

from eqrl_offline.data import Store
from eqrl_offline.proxy.score import ScoreConfig, read_scores, score
from eqrl_offline.sampler.flow import load_flow_sampler

ray = pytest.importorskip("ray")


@pytest.fixture(scope="module")
def ray_local():
    from eqrl_offline.scale.ray_engine import init_ray

    init_ray(None, num_cpus=2)
    yield
    ray.shutdown()


@pytest.fixture(scope="module")
def sampler_dir(store3, tmp_path_factory, tiny_flow_sampler):
    return tiny_flow_sampler(tmp_path_factory.mktemp("raysmp"), horizon=12, store=Store(store3))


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


def test_rerun_with_another_grid_is_refused_and_force_starts_over(ray_local, store3, sampler_dir, tmp_path):
    from eqrl_offline.errors import EqrlError
    from eqrl_offline.scale.ray_engine import score_ray

    _ray_score(store3, sampler_dir, tmp_path / "ray.parquet")
    sorted((tmp_path / "ray.parquet").glob("part-*.parquet"))[0].unlink()
    other = ScoreConfig(**{**CFG, "ks": [3, 4]})
    st, smp = Store(store3), load_flow_sampler(sampler_dir)
    with pytest.raises(EqrlError, match="another grid, store, sampler or seed"):
        score_ray(st, smp, tmp_path / "ray.parquet", other, str(store3), str(sampler_dir), workers=2)
    meta = score_ray(st, smp, tmp_path / "ray.parquet", other, str(store3), str(sampler_dir), workers=2, force=True)
    t = read_scores(tmp_path / "ray.parquet")
    assert sorted(t["K"].unique().to_list()) == [3, 4] and meta["shards_run"] == meta["shards"]


def test_eval_ray_equals_local_down_to_the_plans(ray_local, tmp_path, tiny_flow_sampler):
    from eqrl_offline.scale.ray_engine import eval_ray
    from eqrl_offline.sim.evaluate import EvalSpec, eval_seeds, evaluate_local
    from eqrl_offline.sim.methods import MethodSpec
    from eqrl_offline.sim.summary import summarize

    d = tiny_flow_sampler(tmp_path / "smp", hidden=16)
    spec = EvalSpec("peg-insert-side-v3", str(d), [MethodSpec("fixed:2,8", 2, 8)], eval_seeds(4), max_steps=40,
                    batch_envs=2, log_steps=False, workers=1)
    local, _ = evaluate_local(spec)
    viaray, _ = eval_ray(spec.__class__(**{**spec.__dict__, "workers": 2}))
    wall = ("inference_s", "time_s", "inference_s_by_profile", "time_s_by_profile")  # the measured ones are wall times
    strip = lambda s: {k: v for k, v in s.items() if k not in wall}  # noqa: E731
    a, b = summarize(local["fixed:2,8"], 80.0), summarize(viaray["fixed:2,8"], 80.0)
    assert json.dumps(strip(a), sort_keys=True) == json.dumps(strip(b), sort_keys=True)
    assert [q["K"] for r in local["fixed:2,8"] for q in r.queries] == [q["K"] for r in viaray["fixed:2,8"] for q in r.queries]
    assert pl.Series([r.length for r in local["fixed:2,8"]]).to_list() == [r.length for r in viaray["fixed:2,8"]]
    # the random sampler never succeeds, so equal summaries say little: the planned chunks themselves must match
    plans_a = np.stack([q["plan"] for r in local["fixed:2,8"] for q in r.queries])
    plans_b = np.stack([q["plan"] for r in viaray["fixed:2,8"] for q in r.queries])
    assert plans_a.shape[0] > 8 and np.array_equal(plans_a, plans_b)
