"""Ingest: LeRobot v3.0 / v2.1 -> store, values, stats, chunk windows, atomicity."""

from __future__ import annotations

import json

import numpy as np
import pyarrow.parquet as pq
import pytest

from eqrl_offline.data import Store, ingest
from eqrl_offline.errors import EqrlError


def _parquet_matrix(path, col):
    t = pq.read_table(path, columns=[col]).column(col).combine_chunks()
    return np.asarray(t.flatten()).reshape(len(t), -1)


def test_v21_fixture_values_and_episodes(v21, tmp_path):
    m = ingest(v21, tmp_path / "st")
    assert (m["episodes"], m["frames"], m["fps"], m["codebase_version"]) == (3, 31, 10.0, "v2.1")
    assert m["tasks"] == {"0": "stack the cups"}
    s = Store(tmp_path / "st")
    assert s.episodes["length"].to_list() == [8, 13, 10]
    expected = np.concatenate([_parquet_matrix(v21 / f"data/chunk-000/episode_{i:06d}.parquet", "action") for i in range(3)])
    np.testing.assert_array_equal(s.actions(), expected.astype(np.float32))
    assert s.states().shape == (31, 7)
    assert m["images"] == ["observation.images.wrist"]


def test_v30_fixture_two_tasks(v30, tmp_path):
    m = ingest(v30, tmp_path / "st")
    assert (m["episodes"], m["frames"], m["fps"]) == (3, 38, 20.0)
    assert m["tasks"] == {"0": "task 0", "1": "task 1"}
    s = Store(tmp_path / "st")
    assert s.episodes["task"].to_list() == ["task 0", "task 1", "task 0"]
    np.testing.assert_array_equal(s.actions(), _parquet_matrix(v30 / "data/chunk-000/file-000.parquet", "action"))


@pytest.mark.parametrize("fixture", ["v21", "v30"])
def test_stats_agree_with_lerobot(fixture, request, tmp_path):
    m = ingest(request.getfixturevalue(fixture), tmp_path / "st")
    for key in ("observation.state", "action"):
        diffs = m["stats_vs_source"][key]
        assert set(diffs) == {"mean", "std", "min", "max"}
        assert max(diffs.values()) < 1e-5, diffs


def test_several_files_and_chunks(v30, tmp_path):
    """The same frames split over two files in chunk-000 and one in chunk-001 ingest identically."""
    src = v30 / "data/chunk-000/file-000.parquet"
    t = pq.read_table(src)
    ref = ingest(v30, tmp_path / "ref")
    src.unlink()
    (v30 / "data/chunk-001").mkdir()
    pq.write_table(t.slice(0, 12), v30 / "data/chunk-000/file-000.parquet")
    pq.write_table(t.slice(12, 17), v30 / "data/chunk-000/file-001.parquet")
    pq.write_table(t.slice(29), v30 / "data/chunk-001/file-000.parquet")
    m = ingest(v30, tmp_path / "split")
    assert m["frames"] == ref["frames"] == 38
    np.testing.assert_array_equal(Store(tmp_path / "split").actions(), Store(tmp_path / "ref").actions())
    assert m["source_fingerprint"] != ref["source_fingerprint"]


def test_episode_selection(v30, tmp_path):
    m = ingest(v30, tmp_path / "st", episodes="0,2")
    assert (m["episodes"], m["frames"]) == (2, 21)
    with pytest.raises(EqrlError, match="episode"):
        ingest(v30, tmp_path / "st2", episodes="7")


def test_chunk_windows_masks_at_episode_end(v30, tmp_path):
    ingest(v30, tmp_path / "st")
    s = Store(tmp_path / "st")
    a = s.actions()
    # episode 0 has rows 0..11; row 10 with H=4 sees rows 10, 11 then the episode ends
    w = s.chunk_windows(np.array([0, 10, 11, 12]), 4)
    assert w.actions.shape == (4, 4, 7)
    assert w.mask.tolist() == [[True] * 4, [True, True, False, False], [True, False, False, False], [True] * 4]
    np.testing.assert_array_equal(w.actions[1, :2], a[10:12])
    np.testing.assert_array_equal(w.actions[3], a[12:16])  # episode 1 starts at row 12
    np.testing.assert_array_equal(w.actions[1, 2:], np.repeat(a[11:12], 2, axis=0))  # pad never crosses episodes


def test_interrupted_write_leaves_old_store_intact(v30, tmp_path, monkeypatch):
    out = tmp_path / "st"
    ingest(v30, out)
    before = (out / "manifest.json").read_text()
    import eqrl_offline.data.store as store_mod

    def boom(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(store_mod, "write_json_atomic", boom)
    with pytest.raises(KeyboardInterrupt):
        ingest(v30, out, episodes="0", force=True)
    assert (out / "manifest.json").read_text() == before
    assert json.loads(before)["episodes"] == 3
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []


def test_record_ingest_round_trip_matches_the_expert(recorded3, store3):
    """Replaying the stored actions from the recorded seeds reproduces the stored states."""
    from eqrl_offline.sim.metaworld_env import make_metaworld, reset_seeded

    s = Store(store3)
    meta = json.loads((recorded3 / "meta" / "eqrl_record.json").read_text())
    assert s.manifest["episodes"] == 3 and len(meta["episode_seeds"]) == 3
    env = make_metaworld("peg-insert-side-v3")
    for ep, seed in enumerate(meta["episode_seeds"]):
        rows = s.episode_rows(ep)
        states, actions = s.states()[rows.start:rows.stop], s.actions()[rows.start:rows.stop]
        obs = reset_seeded(env, seed)
        np.testing.assert_allclose(states[0], obs, atol=1e-6)
        for t in range(len(rows) - 1):
            obs, *_ = env.step(actions[t].astype(np.float64))
            np.testing.assert_allclose(states[t + 1], obs, atol=2e-3)
    assert s.episodes["success"].to_list() == [True, True, True]
    assert "observation.images.corner" in s.manifest["images"]


@pytest.mark.slow
def test_same_seed_records_same_dataset(recorded3, tmp_path):
    from eqrl_offline.sim.metaworld_env import ExpertNoise
    from eqrl_offline.sim.record import RecordConfig, record

    meta = json.loads((recorded3 / "meta" / "eqrl_record.json").read_text())
    record(RecordConfig(task="peg-insert-side-v3", episodes=3, out=tmp_path / "again", seed=5,
                        noise=ExpertNoise(0.1, 0.3), cameras=("corner",), image_size=16))
    a = pq.read_table(recorded3 / "data/chunk-000/file-000.parquet", columns=["observation.state", "action"])
    b = pq.read_table(tmp_path / "again/data/chunk-000/file-000.parquet", columns=["observation.state", "action"])
    assert a.equals(b)
    assert json.loads((tmp_path / "again/meta/eqrl_record.json").read_text())["episode_seeds"] == meta["episode_seeds"]


def test_lerobot_written_v30_with_several_files_images_and_two_tasks(tmp_path):
    """A dataset written by LeRobotDataset itself, with tiny file size limits so it spans several data files."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from typer.testing import CliRunner

    from eqrl_cli.main import app

    feats = {"observation.state": {"dtype": "float32", "shape": (3,), "names": None},
             "action": {"dtype": "float32", "shape": (2,), "names": None},
             "observation.images.cam": {"dtype": "image", "shape": (8, 8, 3), "names": ["height", "width", "channels"]}}
    ds = LeRobotDataset.create(repo_id="eqrl/multi", fps=15, features=feats, root=tmp_path / "ds", use_videos=False,
                               data_files_size_in_mb=0.001)
    rng = np.random.default_rng(0)
    lengths = [7, 5, 9, 6]
    for ep, n in enumerate(lengths):
        for _ in range(n):
            ds.add_frame({"observation.state": rng.normal(size=3).astype(np.float32),
                          "action": rng.normal(size=2).astype(np.float32),
                          "observation.images.cam": rng.integers(0, 255, (8, 8, 3), dtype=np.uint8),
                          "task": "pick" if ep % 2 == 0 else "place"})
        ds.save_episode()
    ds.finalize()
    files = sorted((tmp_path / "ds" / "data").glob("chunk-*/file-*.parquet"))
    assert len(files) >= 2
    r = CliRunner().invoke(app, ["ingest", str(tmp_path / "ds"), "--out", str(tmp_path / "st"), "--json"])
    assert r.exit_code == 0, r.output
    doc = json.loads(r.output)
    assert doc["episodes"] == 4 and doc["frames"] == sum(lengths)
    assert sorted(doc["tasks"].values()) == ["pick", "place"] and doc["images"] == ["observation.images.cam"]
    assert Store(tmp_path / "st").episodes["length"].to_list() == lengths
