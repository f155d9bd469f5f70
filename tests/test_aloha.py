"""ALOHA transfer-cube and insertion: the scripted bimanual experts, ``eqrl record --sim aloha:...`` and its refusals."""

from __future__ import annotations

import json

import numpy as np
import polars as pl
import pytest
from typer.testing import CliRunner

pytest.importorskip("gym_aloha", reason="the 'aloha' extra is not installed")

from eqrl_cli.main import app  # noqa: E402
from eqrl_offline.experiments.aloha_experts import episode  # noqa: E402
from eqrl_offline.sim.aloha_env import make_aloha, reset_aloha  # noqa: E402
from eqrl_offline.sim.aloha_expert import AlohaExpert  # noqa: E402

HELD_OUT = 1_000_000  # eval's env seeds; recordings use 0, 1, 2, ...


def expert_episode(task: str, seed: int, mode: str) -> tuple[np.ndarray, bool]:
    return episode(make_aloha(task), AlohaExpert(task, np.random.default_rng(0)), seed, mode)


def replay(task: str, seed: int, actions: np.ndarray) -> bool:
    return episode(make_aloha(task), None, seed, actions=actions)[1]


@pytest.mark.parametrize("task,modes", [("insertion", ("roll0", "roll180")), ("transfer-cube", ("roll+90", "roll-90"))])
def test_the_expert_succeeds_in_each_mode_on_held_out_seeds(task, modes):
    for seed in (HELD_OUT, HELD_OUT + 1):
        for mode in modes:
            assert expert_episode(task, seed, mode)[1], (task, seed, mode)


def test_the_average_of_the_insertion_modes_fails():
    """Roll 0 and roll 180 pinch the peg across; their mean (wrist rotate pi/2) closes along its 12 cm length."""
    seed = HELD_OUT + 2
    a, ok_a = expert_episode("insertion", seed, "roll0")
    b, ok_b = expert_episode("insertion", seed, "roll180")
    assert ok_a and ok_b
    assert abs(a[150, 12] - b[150, 12]) == pytest.approx(np.pi, abs=1e-3)  # the right wrist, once the peg is held
    assert not replay("insertion", seed, (a + b) / 2)


def test_the_object_poses_follow_the_seed():
    env = make_aloha("insertion")
    a, b, c = reset_aloha(env, 7), reset_aloha(env, 7), reset_aloha(env, 8)
    assert a.shape == (28,) and np.array_equal(a, b) and not np.array_equal(a, c)
    assert -0.2 <= a[21] <= -0.1 and 0.1 <= a[14] <= 0.2  # socket on the left, peg on the right (gym-aloha's ranges)


def record(tmp_path, name: str, *args: str):
    out = tmp_path / name
    r = CliRunner().invoke(app, ["record", "--out", str(out), *args])
    return r, out


def frames(root) -> pl.DataFrame:
    return pl.concat([pl.read_parquet(f) for f in sorted(root.glob("data/*/*.parquet"))])


def test_record_writes_a_lerobot_dataset_with_the_modes_and_repeats_itself(tmp_path):
    args = ("--sim", "aloha:insertion", "--episodes", "3", "--modes", "peg-roll", "--seed", "5")
    r, a = record(tmp_path, "a", *args)
    assert r.exit_code == 0, r.output
    _, b = record(tmp_path, "b", *args)
    info = json.loads((a / "meta" / "info.json").read_text())
    assert info["fps"] == 50 and info["robot_type"] == "aloha" and info["total_episodes"] == 3
    assert info["features"]["observation.state"]["shape"] == [14]
    assert info["features"]["observation.environment_state"]["shape"] == [14]
    assert info["features"]["action"]["shape"] == [14]
    meta = json.loads((a / "meta" / "eqrl_record.json").read_text())
    assert meta["sim"] == "aloha" and meta["episode_seeds"] == [5, 6, 7] and meta["strategy"] == "peg-roll"
    assert len(meta["episode_modes"]) == 3 and set(meta["episode_modes"]) <= {"roll0", "roll180"}
    fa, fb = frames(a), frames(b)
    assert fa.equals(fb)  # same seed, same episodes
    assert meta["post_success_steps"] == 0
    # each episode ends at the expert's success (the env ends it there, as in eval), which the recorded reward shows
    for ep in fa.partition_by("episode_index"):
        success, reward = (np.ravel(ep[k].to_list()) for k in ("next.success", "next.reward"))
        assert success[-1] and reward[-1] == 4.0 and not success[:-1].any() and 200 < len(success) < 400
        wrist = np.array(ep["action"].to_list())[150, 12]
        mode = meta["episode_modes"][ep["episode_index"][0]]
        assert abs(wrist) == pytest.approx(np.pi if mode == "roll180" else 0.0, abs=1e-3)
    r = CliRunner().invoke(app, ["ingest", str(a), "--out", str(tmp_path / "store")])
    assert r.exit_code == 0, r.output


def test_record_renders_the_top_camera(tmp_path):
    r, out = record(tmp_path, "cam", "--sim", "aloha:transfer-cube", "--episodes", "1", "--camera", "top",
                    "--image-size", "24")
    assert r.exit_code == 0, r.output
    info = json.loads((out / "meta" / "info.json").read_text())
    assert info["features"]["observation.images.top"]["shape"] == [24, 24, 3]
    assert info["features"]["observation.environment_state"]["shape"] == [7]


@pytest.mark.parametrize("args,flag", [
    (["--sim", "aloha:cube-stack"], "--sim"),
    (["--sim", "aloha:insertion", "--camera", "wrist"], "--camera"),
    (["--sim", "aloha:transfer-cube", "--modes", "peg-roll"], "--modes"),
    (["--sim", "aloha:insertion", "--modes", "wall-side"], "--modes"),
    (["--sim", "aloha:insertion", "--state-dims", "4"], "--state-dims"),
    (["--sim", "aloha:insertion", "--action-noise", "0.1"], "--action-noise"),
    (["--sim", "aloha:insertion", "--max-steps", "401"], "--max-steps"),
    (["--sim", "aloha:insertion", "--via-offset", "0.2"], "--via-offset"),
    (["--sim", "aloha:insertion", "--camera", "top", "--image-size", "481"], "--image-size"),
    (["--sim", "metaworld:no-such-task"], "--sim"),
])
def test_record_refuses_bad_aloha_input_in_one_line(tmp_path, args, flag):
    r, out = record(tmp_path, "x", "--episodes", "1", *args)
    assert r.exit_code == 2, r.output
    lines = [x for x in r.output.splitlines() if x.strip()]
    assert len(lines) == 1 and flag in lines[0], r.output
    assert not out.exists()


def test_eval_refuses_a_sampler_of_the_other_task(tmp_path):
    from synthetic import write_tiny_flow

    write_tiny_flow(tmp_path, obs_dim=21, action_dim=14, horizon=10, hidden=16)  # transfer-cube's 21-d observation
    r = CliRunner().invoke(app, ["eval", "--sim", "aloha:insertion", "--sampler", str(tmp_path), "--out",
                                 str(tmp_path / "ev"), "--method", "fixed:2,4", "--episodes", "1"])
    assert r.exit_code == 2, r.output
    assert "28" in r.output and "21" in r.output
    assert not (tmp_path / "ev").exists()


@pytest.mark.slow
def test_lerobot_train_accepts_an_aloha_recording(tmp_path):
    from lerobot_checks import lerobot_train

    r, root = record(tmp_path, "ds", "--sim", "aloha:transfer-cube", "--episodes", "2")
    assert r.exit_code == 0, r.output
    policy = lerobot_train(root, tmp_path / "train", n_obs_steps=1, repo_id="local/aloha")
    config = json.loads((policy / "config.json").read_text())
    assert config["input_features"]["observation.environment_state"]["shape"] == [7]
    assert config["output_features"]["action"]["shape"] == [14]


def test_the_experts_report_counts_each_mode_and_the_average(tmp_path):
    from eqrl_offline.experiments.aloha_experts import main

    main(["--episodes", "1", "--tasks", "insertion", "--report-dir", str(tmp_path)])
    doc = json.loads((tmp_path / "aloha-experts.json").read_text())
    rows = doc["tasks"][0]["rows"]
    assert {m: r["successes"] for m, r in rows.items()} == {"roll0": 1, "roll180": 1, "average": 0}
    assert "| insertion | `peg-roll` | average | 0.00 (0/1) |" in (tmp_path / "aloha-experts.md").read_text()
