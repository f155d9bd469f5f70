"""eqrl score: prefix sharing equals the naive loop, episode-end masks, determinism, refusals."""

from __future__ import annotations

import numpy as np
import polars as pl
import pytest
from typer.testing import CliRunner

from eqrl_cli.main import app
from eqrl_offline.data import Store
from eqrl_offline.errors import EqrlError
from eqrl_offline.proxy.metrics import drift_after_prefix, per_step_error, prefix_metrics
from eqrl_offline.proxy.score import ScoreConfig, parse_grid, read_meta, score
from eqrl_offline.sampler.flow import load_flow_sampler


@pytest.fixture(scope="module")
def tiny_sampler_dir(store3, tmp_path_factory, tiny_flow_sampler):
    return tiny_flow_sampler(tmp_path_factory.mktemp("smp"), horizon=12, store=Store(store3))


def naive_scores(store, sampler, rows, ks, cs, seeds, seed):
    """Regenerate a chunk for every (K, C) cell and score only that prefix (the slow reference)."""
    std = store.stats("action")["std"].clip(1e-6)
    out = {}
    for r in rows:
        w = np.random.default_rng([seed, int(r)]).standard_normal((seeds, *sampler.latent_shape)).astype(np.float32)
        win = store.chunk_windows(np.full(seeds, r), sampler.horizon)
        for k in ks:
            for c in cs:
                pred = sampler.sample(np.repeat(store.states()[[r]], seeds, 0), w, k)
                e = per_step_error(pred[:, :c], win.actions[:, :c], std, np.arange(store.action_dim))
                m = win.mask[:, :c]
                for s in range(seeds):
                    out[(int(r), k, c, s)] = (e[s][m[s]].mean() if m[s].any() else np.nan, int(m[s].sum()))
    return out


def test_prefix_sharing_gives_the_naive_loops_numbers(store3, tiny_sampler_dir, tmp_path):
    st, smp = Store(store3), load_flow_sampler(tiny_sampler_dir)
    cfg = ScoreConfig(ks=[1, 3], cs=[2, 5, 12], seeds=2, stride=17, batch=8, seed=3)
    meta = score(st, smp, tmp_path / "s.parquet", cfg)
    df = pl.read_parquet(tmp_path / "s.parquet")
    rows = np.unique(df["row"].to_numpy())
    ref = naive_scores(st, load_flow_sampler(tiny_sampler_dir), rows, cfg.ks, cfg.cs, cfg.seeds, cfg.seed)
    assert df.height == len(ref) == meta["rows"]
    for r in df.iter_rows(named=True):
        mse, n = ref[(r["row"], r["K"], r["C"], r["seed"])]
        assert r["mse"] == pytest.approx(mse, rel=1e-5, abs=1e-6) and r["n_valid"] == n
    # the cost is sum_K K NFE per state and draw, not |C| times that
    assert meta["nfe"] == len(rows) * cfg.seeds * sum(cfg.ks)


def test_masks_at_episode_end_and_truncation_flag(store3, tiny_sampler_dir, tmp_path):
    st, smp = Store(store3), load_flow_sampler(tiny_sampler_dir)
    score(st, smp, tmp_path / "s.parquet", ScoreConfig(ks=[2], cs=[12], seeds=1, stride=1))
    df = pl.read_parquet(tmp_path / "s.parquet")
    lengths = dict(zip(st.episodes["episode_index"].to_list(), st.episodes["length"].to_list(), strict=True))
    df = df.with_columns(pl.col("episode_index").replace_strict(lengths).alias("len"))
    expect = np.minimum(12, df["len"].to_numpy() - df["frame_index"].to_numpy())
    np.testing.assert_array_equal(df["n_valid"].to_numpy(), expect)
    np.testing.assert_array_equal(df["truncated"].to_numpy(), expect < 12)
    assert df["truncated"].sum() == 11 * st.manifest["episodes"]


def test_prefix_metric_values():
    err = np.array([[1.0, 2.0, 3.0, 4.0]])
    mask = np.array([[True, True, True, False]])
    m = prefix_metrics(err, mask, [1, 2, 4])
    assert m["mse"].tolist() == [[1.0, 1.5, 2.0]] and m["sum"].tolist() == [[1.0, 3.0, 6.0]]
    assert m["last"].tolist() == [[1.0, 2.0, 3.0]] and m["n_valid"].tolist() == [[1, 2, 3]]
    pred, exp = np.ones((1, 3, 1)), np.zeros((1, 3, 1))
    assert drift_after_prefix(pred, exp, np.ones((1, 3), bool), np.ones(1), np.arange(1), [1, 3]).tolist() == [[1.0, 9.0]]


def test_same_seed_same_table_and_provenance(store3, tiny_sampler_dir, tmp_path):
    st, smp = Store(store3), load_flow_sampler(tiny_sampler_dir)
    cfg = ScoreConfig(ks=[1, 2], cs=[3, 6], seeds=3, stride=9, seed=7)
    score(st, smp, tmp_path / "a.parquet", cfg)
    score(st, smp, tmp_path / "b.parquet", cfg)
    assert pl.read_parquet(tmp_path / "a.parquet").equals(pl.read_parquet(tmp_path / "b.parquet"))
    meta = read_meta(tmp_path / "a.parquet")
    assert meta["grid"] == {"K": [1, 2], "C": [3, 6]} and meta["store_fingerprint"] == st.fingerprint
    assert meta["sampler_id"] == smp.sampler_id and "mse" in meta["metrics"]
    cfg.seed = 8
    score(st, smp, tmp_path / "c.parquet", cfg)
    assert not pl.read_parquet(tmp_path / "a.parquet").equals(pl.read_parquet(tmp_path / "c.parquet"))


@pytest.mark.parametrize("args,needle", [
    (["--k", "0:3"], "--k: '0:3': values must be >= 1, got 0"),
    (["--c", "5:40"], "--c: C = 40 exceeds the sampler's horizon H = 12"),
    (["--k", "5:1"], "--k: '5:1' is an empty range"),
    (["--c", "a,b"], "--c: 'a,b' is not a list like 1,2,5 or an inclusive range"),
    (["--draws", "0"], "--draws"),
    (["--discrete", "x"], "--discrete: 'x' is not a list"),
    (["--engine", "spark"], "--engine"),
    (["--device", "gpu"], "--device"),
])
def test_bad_grid_is_refused_in_one_line(store3, tiny_sampler_dir, tmp_path, args, needle):
    r = CliRunner().invoke(app, ["score", str(store3), "--sampler", str(tiny_sampler_dir), "--out",
                                 str(tmp_path / "s.parquet"), *args])
    assert r.exit_code == 2
    assert needle in r.output and len(r.output.strip().splitlines()) == 1
    assert not (tmp_path / "s.parquet").exists()


def test_sampler_with_other_action_dim_is_refused_by_name(store3, tmp_path):
    from synthetic import write_tiny_flow

    smp = load_flow_sampler(write_tiny_flow(tmp_path, action_dim=3, horizon=8, hidden=16, latent="tiled"))
    with pytest.raises(EqrlError, match=f"sampler {smp.sampler_id} has action dim 3, store .* has 4"):
        score(Store(store3), smp, tmp_path / "s.parquet", ScoreConfig(ks=[1], cs=[2]))
    assert parse_grid("1:7:3", "--k") == [1, 4, 7]


def test_scores_report_takes_its_name_from_name_or_the_store(store3, tiny_sampler_dir, tmp_path):
    """`report scores --name N` writes scores-N.md (two samplers' reports on one store live side by side)."""
    sc = tmp_path / "s.parquet"
    r = CliRunner().invoke(app, ["score", str(store3), "--sampler", str(tiny_sampler_dir), "--out", str(sc), "--k", "1,2",
                                 "--c", "4,8", "--stride", "30"])
    assert r.exit_code == 0, r.output
    rep = tmp_path / "rep"
    r = CliRunner().invoke(app, ["report", "scores", str(sc), "--store", str(store3), "--name", "peg3-full",
                                 "--report-dir", str(rep)])
    assert r.exit_code == 0, r.output
    assert (rep / "scores-peg3-full.md").is_file() and (rep / "scores-peg3-full-heatmap.png").is_file()
    assert "# Scores: peg3-full" in (rep / "scores-peg3-full.md").read_text()
    r = CliRunner().invoke(app, ["report", "scores", str(sc), "--store", str(store3), "--report-dir", str(rep)])
    assert r.exit_code == 0 and (rep / f"scores-{store3.name}.md").is_file()
    r = CliRunner().invoke(app, ["report", "scores", str(sc), "--store", str(store3), "--name", "../up",
                                 "--report-dir", str(rep)])
    assert r.exit_code == 2 and "--name" in r.output and len(r.output.strip().splitlines()) == 1
