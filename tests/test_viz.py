"""eqrl viz trajectory: the .rrd read back has the entity paths and the logged values."""

from __future__ import annotations

import json

import polars as pl
import pytest
from typer.testing import CliRunner

from eqrl_cli.main import app
from eqrl_offline.viz.readback import read_scalars, verify


@pytest.fixture(scope="module")
def eval_dir(tmp_path_factory, tiny_flow_sampler):
    d = tmp_path_factory.mktemp("viz")
    tiny_flow_sampler(d / "smp")
    r = CliRunner().invoke(app, ["eval", "--sim", "metaworld:peg-insert-side", "--sampler", str(d / "smp"), "--out",
                                 str(d / "ev"), "--method", "fixed:3,10", "--method", "fixed:1,16", "--episodes", "1",
                                 "--max-steps", "30"])
    assert r.exit_code == 0, r.output
    return d / "ev"


def test_recording_from_eval_dir_reads_back(eval_dir, tmp_path):
    out = tmp_path / "t.rrd"
    r = CliRunner().invoke(app, ["viz", "trajectory", str(eval_dir), "--episode", "0", "--method", "fixed:3,10",
                                 "--method", "fixed:1,16", "--out", str(out)])
    assert r.exit_code == 0, r.output
    verify(out)
    data = read_scalars(out)
    for root in ("fixed_3_10", "fixed_1_16"):
        for ent in ("schedule/K", "schedule/C", "budget/nfe_running", "difficulty/s", "difficulty/q_std", "budget/success",
                    "actions/executed/dim0", "world/ee", "world/ee_path", "queries", "plan/dim0", "camera/corner"):
            assert f"/{root}/{ent}" in data, (root, ent, sorted(data)[:20])
    q = pl.read_parquet(eval_dir / "queries.parquet").filter(pl.col("method") == "fixed:3,10").sort("t")
    ks = data["/fixed_3_10/schedule/K"]
    assert [f for f, _ in ks] == q["t"].to_list() == [0, 10, 20]
    assert [v[0] for _, v in ks] == [3.0, 3.0, 3.0]
    assert [v[0] for _, v in data["/fixed_1_16/schedule/C"]] == [16.0, 16.0]
    nfe = data["/fixed_3_10/budget/nfe_running"]  # at each query, and held to the episode's last step
    assert [f for f, _ in nfe] == [0, 10, 20, 29] and [v[0] for _, v in nfe] == pytest.approx([0.3] * 4)
    assert "/fixed_3_10/budget/lower" not in data  # a fixed cell has no budget band
    steps = pl.read_parquet(eval_dir / "steps.parquet").filter(pl.col("method") == "fixed:3,10").sort("t")
    executed = data["/fixed_3_10/actions/executed/dim2"]
    assert len(executed) == steps.height == 30
    assert executed[5][1][0] == pytest.approx(steps["action"][5][2], rel=1e-5)


def test_recording_from_a_dataset_root(recorded3, tmp_path):
    out = tmp_path / "d.rrd"
    r = CliRunner().invoke(app, ["viz", "trajectory", str(recorded3), "--episode", "1", "--out", str(out)])
    assert r.exit_code == 0, r.output
    verify(out)
    data = read_scalars(out)
    assert "/dataset/actions/expert/dim3" in data and "/dataset/world/object" in data
    assert "/dataset/camera/corner" in data  # the recorded camera frames


@pytest.mark.parametrize("make", ["missing", "corrupt", "empty"])
def test_bad_source_gives_one_clear_line(tmp_path, make, eval_dir):
    import shutil

    src = tmp_path / "src"
    if make == "corrupt":
        shutil.copytree(eval_dir, src)
        (src / "queries.parquet").write_bytes(b"not parquet")
    elif make == "empty":
        src.mkdir()
    r = CliRunner().invoke(app, ["viz", "trajectory", str(src), "--out", str(tmp_path / "x.rrd")])
    assert r.exit_code == 2
    lines = r.output.strip().splitlines()
    assert len(lines) == 1 and str(src) in lines[0]
    assert not (tmp_path / "x.rrd").exists()


def test_offline_schedule_from_store_and_adaptor(store3, eval_dir, tmp_path):
    """train-offline through the CLI (tiny run), then the adaptor's schedule along an expert episode, no sim."""
    smp = eval_dir.parent / "smp"
    r = CliRunner().invoke(app, ["train-offline", str(store3), "--sampler", str(smp), "--preset", "metaworld",
                                 "--steps", "40", "--out", str(tmp_path / "ad"), "--set", "num_qs=3", "--set", "hidden=32",
                                 "--set", "warmup_queries=16", "--set", "batch=32", "--set", "k_max=4", "--set", "c_max=16",
                                 "--set", "c0=10", "--set", "k0=3", "--set", "k_min=1", "--set", "log_every=10"])
    assert r.exit_code == 0, r.output
    assert (tmp_path / "ad" / "metrics.parquet").is_file() and (tmp_path / "ad" / "adaptor.safetensors").is_file()
    out = tmp_path / "s.rrd"
    r = CliRunner().invoke(app, ["viz", "trajectory", str(store3), "--episode", "0", "--adaptor", str(tmp_path / "ad"),
                                 "--sampler", str(smp), "--out", str(out)])
    assert r.exit_code == 0, r.output
    verify(out)
    data = read_scalars(out)
    ks = [v[0] for _, v in data["/ad/schedule/K"]]
    frames = [f for f, _ in data["/ad/schedule/C"]]
    cs = [v[0] for _, v in data["/ad/schedule/C"]]
    assert all(1 <= k <= 4 for k in ks) and frames[0] == 0
    assert all(b - a == c for a, b, c in zip(frames, frames[1:], cs, strict=False))  # next query at t + L
    assert "/ad/actions/expert/dim0" in data
    lo, hi = [v[0] for _, v in data["/ad/budget/lower"]], [v[0] for _, v in data["/ad/budget/upper"]]
    cfg = json.loads((tmp_path / "ad" / "config.json").read_text())["eqrl"]  # the band at the end of training, flat
    assert lo == pytest.approx([cfg["nfe_lower"]] * 2) and hi == pytest.approx([cfg["nfe_upper_anneal"]] * 2)
    assert cfg["nfe_upper_anneal"] != cfg["nfe_upper"]  # the annealed upper band, not the starting one


def test_sim_frames_are_the_replayed_episode_and_stop_where_a_replay_leaves_the_log(eval_dir, tmp_path):
    """The scene camera of an eval episode, rendered by replaying it from its env seed and logged actions: the
    replayed states equal the logged ones at every step (the frames stop, said in a line, where they do not), frames
    fall every N steps, and the replay repeats exactly."""
    import numpy as np

    from eqrl_offline.viz.replay import replay_frames
    from eqrl_offline.viz.trajectory import traces_from_eval

    (tr,) = traces_from_eval(eval_dir, 0, ["fixed:3,10"])
    frames, why = replay_frames(tr.task, tr.seed, tr.states, tr.actions, size=32, every=4)
    assert why is None and sorted(frames) == list(range(0, len(tr.states), 4)) and frames[0].shape == (32, 32, 3)
    assert frames[0].dtype == np.uint8 and frames[0].std() > 5  # a rendered scene, not a blank frame
    assert not np.array_equal(frames[0], frames[28])  # the arm moved
    again, _ = replay_frames(tr.task, tr.seed, tr.states, tr.actions, size=32, every=4)
    assert all(np.array_equal(frames[t], again[t]) for t in frames)
    bad = tr.states.copy()
    bad[11, 0] += 0.01  # 1 cm off the log at step 11: no frame from there on
    cut, why = replay_frames(tr.task, tr.seed, bad, tr.actions, size=32, every=4)
    assert sorted(cut) == [0, 4, 8] and "frames stop at step 11 of 30" in why
    assert all(np.array_equal(cut[t], frames[t]) for t in cut)
    out = tmp_path / "n.rrd"
    r = CliRunner().invoke(app, ["viz", "trajectory", str(eval_dir), "--method", "fixed:3,10", "--camera-size", "0",
                                 "--out", str(out)])
    assert r.exit_code == 0, r.output
    assert "/fixed_3_10/camera/corner" not in read_scalars(out)


@pytest.mark.parametrize("args, flag", [(["--camera-size", "8"], "--camera-size"),
                                        (["--camera-every", "0"], "--camera-every")])
def test_bad_camera_options_give_one_line_and_no_file(eval_dir, tmp_path, args, flag):
    out = tmp_path / "x.rrd"
    r = CliRunner().invoke(app, ["viz", "trajectory", str(eval_dir), *args, "--out", str(out)])
    assert r.exit_code == 2
    lines = r.output.strip().splitlines()
    assert len(lines) == 1 and flag in lines[0]
    assert not out.exists()


def test_the_blueprint_gives_each_method_its_panels_side_by_side():
    """Per method: camera, K and C, difficulty (its own axis), running NFE against the band, queries; one 3D view."""
    from eqrl_offline.viz.layout import SERIES, blueprint

    def views(node):
        kids = getattr(node, "contents", None)
        if isinstance(kids, (list, tuple)) and not hasattr(node, "origin"):
            return [v for k in kids for v in views(k)]
        return [node]

    top = blueprint(["dsrl", "eqrl"]).root_container
    assert [type(c).__name__ for c in top.contents] == ["Vertical", "Vertical", "Spatial3DView"]  # side by side
    for r, column in zip(("dsrl", "eqrl"), top.contents, strict=False):
        got = {v.name: (type(v).__name__, str(v.origin)) for v in views(column)}
        assert got == {f"{r}: camera": ("Spatial2DView", f"{r}/camera"),
                       f"{r}: K and C": ("TimeSeriesView", f"{r}/schedule"),
                       f"{r}: difficulty s(o), q_std": ("TimeSeriesView", f"{r}/difficulty"),
                       f"{r}: running NFE against the budget": ("TimeSeriesView", f"{r}/budget"),
                       f"{r}: queries": ("TextLogView", f"{r}/queries"),
                       f"{r}: actions": ("TimeSeriesView", f"{r}/actions")}
    assert len({rgb for _, rgb in SERIES.values()}) == len(SERIES)  # every series its own colour
