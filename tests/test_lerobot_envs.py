"""LeRobot's own simulators (``--sim lerobot:<env_type>[/<task>]``): the PushT expert, ``record`` and ``eval`` through
LeRobot's env, the agreement of the first chunk with LeRobot's own rollout path, and every refusal."""

from __future__ import annotations

import json

import numpy as np
import polars as pl
import pytest
from typer.testing import CliRunner

pytest.importorskip("gym_pusht", reason="the 'pusht' extra is not installed")

from eqrl_cli.main import app  # noqa: E402
from eqrl_offline.data.inputs import InputSpec  # noqa: E402
from eqrl_offline.sim.lerobot_env import (  # noqa: E402
    ENV_STATE,
    STATE,
    LeRobotSetup,
    LeRobotSimEnv,
    _mismatch,
    _success,
)
from eqrl_offline.sim.pusht_expert import _rot, block_pose, local_keypoints  # noqa: E402

HELD_OUT = 1_000_000


def pusht_env() -> LeRobotSimEnv:
    return LeRobotSimEnv(LeRobotSetup("pusht", "environment_state_agent_pos", [[STATE, 2], [ENV_STATE, 16]],
                                      InputSpec(), 2, 10.0))


def one_line(r, *needles: str) -> str:
    assert r.exit_code == 2, r.output
    lines = [x for x in r.output.splitlines() if x.strip()]
    assert len(lines) == 1, r.output
    for n in needles:
        assert n in lines[0], lines[0]
    return lines[0]


def test_block_pose_recovers_a_rigid_transform_of_the_t():
    local = local_keypoints()
    assert local.shape == (8, 2)
    pos, angle = np.array([301.5, 122.25]), 2.2
    seen = local @ _rot(angle).T + pos
    got_pos, got_angle = block_pose(seen, local)
    assert np.allclose(got_pos, pos, atol=1e-9) and got_angle == pytest.approx(angle, abs=1e-12)


def test_the_env_gives_lerobots_observation_row_and_repeats_under_a_seed():
    env = pusht_env()
    try:
        a, b, c = env.reset(HELD_OUT), env.reset(HELD_OUT), env.reset(HELD_OUT + 1)
        assert a.shape == (18,) and np.array_equal(a, b) and not np.array_equal(a, c)
        assert env.max_steps == 300 and env.processed[STATE].shape == (1, 2)
        env.reset(HELD_OUT)
        obs, reward, terminated, truncated, info = env.step(a[:2] + 5.0)  # the agent moves toward its target
        assert obs.shape == (18,) and 0.0 <= reward <= 1.0 and info == {"success": 0.0}
        assert np.linalg.norm(obs[:2] - (a[:2] + 5.0)) < np.linalg.norm(a[:2] - (a[:2] + 5.0))
    finally:
        env.close()


def test_success_is_read_as_lerobot_eval_reads_it():
    assert _success({"final_info": {"is_success": np.array([True])}, "is_success": np.array([False])})
    assert not _success({"is_success": np.array([False])}) and _success({"is_success": np.array([True])})
    assert not _success({})


def test_a_frame_of_another_aspect_ratio_is_a_mismatch_a_scaled_one_is_not():
    need = {"observation.images.top": (3, 48, 64)}
    assert _mismatch(need, {"observation.images.top": (3, 480, 640)}, resize=True) is None
    assert "renders it [3, 480, 480]" in _mismatch(need, {"observation.images.top": (3, 480, 480)}, resize=True)
    assert "renders it" in _mismatch(need, {"observation.images.top": (3, 480, 640)}, resize=False)
    assert "does not produce" in _mismatch({"observation.environment_state": (16,)}, {STATE: (2,)}, resize=True)


@pytest.fixture(scope="module")
def pusht_policy(tmp_path_factory):
    """A PushT recording through LeRobot's env, and a DDIM DiffusionPolicy ``lerobot-train`` made of it."""
    from lerobot_checks import lerobot_train

    root = tmp_path_factory.mktemp("pusht")
    r = CliRunner().invoke(app, ["record", "--sim", "lerobot:pusht", "--episodes", "3", "--max-steps", "40",
                                 "--keep-failures", "--out", str(root / "data")])
    assert r.exit_code == 0, r.output
    return root / "data", lerobot_train(root / "data", root / "train", n_obs_steps=1, repo_id="local/pusht")


@pytest.mark.slow
def test_record_writes_lerobots_pusht_features(pusht_policy):
    data, _ = pusht_policy
    info = json.loads((data / "meta" / "info.json").read_text())
    assert info["fps"] == 10 and info["robot_type"] == "pusht" and info["total_episodes"] == 3
    assert info["features"]["observation.state"]["shape"] == [2]
    assert info["features"]["observation.environment_state"]["shape"] == [16]
    df = pl.read_parquet(next((data / "data").rglob("*.parquet")))
    assert df.height == 120  # 3 episodes of the 40-step cap: the expert reaches no success that soon
    first = np.asarray(df["observation.state"][0])
    env = pusht_env()
    try:
        assert np.allclose(first, env.reset(0)[:2], atol=1e-4)  # episode 0 is seed 0, through the same env
    finally:
        env.close()


@pytest.mark.slow
def test_eval_runs_a_lerobot_train_policy_in_lerobots_env(pusht_policy, tmp_path):
    _, policy = pusht_policy
    out = tmp_path / "ev"
    r = CliRunner().invoke(app, ["eval", "--sim", "lerobot:pusht", "--sampler", str(policy), "--method", "base",
                                 "--method", "fixed:5,2", "--method", "bid:2,5,4", "--method", "dvac:5,2,0.5,1,4",
                                 "--episodes", "2", "--max-steps", "24", "--workers", "2", "--envs", "1",
                                 "--out", str(out)])
    assert r.exit_code == 0, r.output
    doc = json.loads((out / "summary.json").read_text())
    assert doc["methods"]["bid:2,5,4"]["rel_nfe"] == pytest.approx(2 * 5 / 4)  # two chunks of 5 steps per query
    assert all(doc["methods"][m]["episodes"] == 2 for m in doc["methods"])
    base, cheap = doc["methods"]["base"], doc["methods"]["fixed:5,2"]
    assert (base["mean_K"], base["mean_C"]) == (10, 4)  # the policy's own num_inference_steps, n_action_steps
    assert base["rel_nfe"] == pytest.approx(10 / 4) and cheap["rel_nfe"] == pytest.approx(5 / 2)
    assert base["episodes"] == 2 and base["mean_length"] == 24
    assert doc["info"]["control_hz"] == 10.0 and doc["info"]["lerobot_env"]["obs_type"] == "environment_state_agent_pos"
    steps = pl.read_parquet(out / "steps.parquet")
    assert steps.filter(pl.col("method") == "base").height == 48


@pytest.mark.slow
def test_the_first_chunk_is_the_one_lerobots_own_path_gives(pusht_policy):
    from eqrl_offline.experiments.lerobot_agreement import first_chunks

    _, policy = pusht_policy
    diffs = first_chunks(policy, "pusht", "environment_state_agent_pos", [HELD_OUT, HELD_OUT + 1])
    assert max(diffs) <= 1e-5, diffs


@pytest.mark.parametrize("sim,needles", [
    ("lerobot:nosuch", ("--sim", "not registered by LeRobot", "pusht")),
    ("lerobot:pusht/NoSuch-v0", ("--sim", "has no task 'NoSuch-v0'", "PushT-v0")),
    ("lerobot:libero", ("--sim", "needs libero", "pip install")),
    ("lerobot:gym_manipulator", ("--sim", "not a simulator")),
    ("lerobot:metaworld/no-such-v3", ("--sim", "has no task", "assembly-v3")),
    ("lerobot:", ("--sim", "lerobot:<env_type>[/<task>]")),
])
def test_eval_refuses_a_bad_lerobot_env_in_one_line(tmp_path, sim, needles):
    sampler = tmp_path / "s"  # an empty folder: the env is refused before any sampler is loaded
    sampler.mkdir()
    r = CliRunner().invoke(app, ["eval", "--sim", sim, "--sampler", str(sampler), "--method", "base", "--out",
                                 str(tmp_path / "ev")])
    one_line(r, *needles)
    assert not (tmp_path / "ev").exists()


@pytest.mark.slow
def test_eval_refuses_a_policy_whose_inputs_the_env_does_not_produce(pusht_policy, tmp_path):
    pytest.importorskip("gym_aloha", reason="the 'aloha' extra is not installed")
    _, policy = pusht_policy
    r = CliRunner().invoke(app, ["eval", "--sim", "lerobot:aloha/AlohaTransferCube-v0", "--sampler", str(policy),
                                 "--method", "base", "--out", str(tmp_path / "ev")])
    one_line(r, "--sampler", "observation.state [2]", "[14]", "observation.images.top")
    r = CliRunner().invoke(app, ["eval", "--sim", "lerobot:pusht", "--sampler", str(policy), "--method", "base",
                                 "--camera", "top", "--out", str(tmp_path / "ev")])
    one_line(r, "--camera", "its own cameras")


@pytest.mark.parametrize("args,needles", [
    (["--sim", "lerobot:robocasa"], ("--sim", "scripted experts for lerobot:pusht, lerobot:aloha")),
    (["--sim", "lerobot:aloha/AlohaTransferCube-v0", "--modes", "nope"], ("--modes", "handover-roll")),
    (["--sim", "lerobot:pusht", "--modes", "x"], ("--modes", "no modes")),
    (["--sim", "lerobot:pusht", "--state-dims", "1"], ("--state-dims", "eqrl's own Meta-World env")),
    (["--sim", "lerobot:pusht", "--max-steps", "301"], ("--max-steps", "1..300")),
    (["--sim", "lerobot:pusht", "--camera", "top"], ("--camera", "state-only")),
])
def test_record_refuses_bad_lerobot_input_in_one_line(tmp_path, args, needles):
    r = CliRunner().invoke(app, ["record", "--episodes", "1", "--out", str(tmp_path / "d"), *args])
    one_line(r, *needles)
    assert not (tmp_path / "d").exists()


@pytest.mark.slow
def test_viz_replays_a_lerobot_episode_with_the_envs_frames(pusht_policy, tmp_path):
    from eqrl_offline.viz.trajectory import add_replayed_frames, traces_from_eval

    _, policy = pusht_policy
    out = tmp_path / "ev"
    r = CliRunner().invoke(app, ["eval", "--sim", "lerobot:pusht", "--sampler", str(policy), "--method", "base",
                                 "--episodes", "1", "--max-steps", "12", "--out", str(out)])
    assert r.exit_code == 0, r.output
    traces = traces_from_eval(out, 0, None)
    assert traces[0].fps == 10.0
    assert add_replayed_frames(traces, 160, 4) == []  # the replay passes through every logged state
    frames = traces[0].images["env"]
    assert sorted(frames) == [0, 4, 8] and frames[0].dtype == np.uint8 and frames[0].shape[2] == 3
    assert not np.array_equal(frames[0], frames[8])  # the agent moved
    r = CliRunner().invoke(app, ["viz", "trajectory", str(out), "--episode", "0", "--out", str(tmp_path / "r.rrd")])
    assert r.exit_code == 0 and (tmp_path / "r.rrd").stat().st_size > 0, r.output


@pytest.mark.slow
def test_train_online_collects_in_a_lerobot_env(pusht_policy, tmp_path):
    _, policy = pusht_policy
    out = tmp_path / "online"
    r = CliRunner().invoke(app, ["train-online", "--sim", "lerobot:pusht", "--sampler", str(policy), "--preset",
                                 "metaworld", "--set", "k0=10", "--set", "c0=4", "--set", "k_min=1", "--set", "c_min=2", "--set", "c_max=4",
                                 "--env-steps", "60", "--envs", "2", "--eval-every", "60", "--eval-episodes", "1",
                                 "--max-steps", "30", "--out", str(out)])
    assert r.exit_code == 0, r.output
    assert "final success" in r.output and (out / "curve.json").is_file()
    curve = json.loads((out / "curve.json").read_text())
    assert curve["curve"][0]["env_steps"] == 0 and curve["env_steps"] >= 60 and curve["settings"]["sim"] == "lerobot"


@pytest.mark.slow
@pytest.mark.parametrize("task,key,dim", [("aloha/AlohaTransferCube-v0", "observation.images.top", 14),
                                          ("metaworld/button-press-topdown-v3", "observation.image", 4)])
def test_lazy_frames_are_lerobots_at_the_steps_asked_for_and_refused_at_the_others(task, key, dim):
    if task.startswith("aloha"):
        pytest.importorskip("gym_aloha", reason="the 'aloha' extra is not installed")
    from eqrl_offline.sim.lerobot_env import env_config, env_features

    shape = env_features(env_config(task, "pixels_agent_pos"))[key]
    setup = LeRobotSetup(task, "pixels_agent_pos", [[STATE, dim]], InputSpec(images={key: shape}), dim, 10.0)
    plain, lazy = LeRobotSimEnv(setup), LeRobotSimEnv(setup, lazy=True)
    try:
        a, b = plain.reset(HELD_OUT), lazy.reset(HELD_OUT)
        assert np.array_equal(a, b) and np.array_equal(plain.policy_inputs().images[key], lazy.policy_inputs().images[key])
        act = np.zeros(dim) if dim == 4 else a[:dim]  # hold still (ALOHA's action is a joint target)
        for t in range(4):
            lazy.want_frames(t == 3)
            a, b = plain.step(act)[0], lazy.step(act)[0]
            assert np.array_equal(a, b)  # the state row never depends on the frames
            if t < 3:
                with pytest.raises(RuntimeError, match="not rendered"):
                    lazy.policy_inputs()
        frame = lazy.policy_inputs().images[key]
        assert frame.shape == (1, *shape) and frame.max() > 0
        assert np.array_equal(frame, plain.policy_inputs().images[key])
    finally:
        plain.close()
        lazy.close()


@pytest.mark.slow
def test_sensitivity_branches_in_a_lerobot_env_around_the_policys_own_cell(pusht_policy, tmp_path):
    _, policy = pusht_policy
    r = CliRunner().invoke(app, ["sensitivity", "--sim", "lerobot:pusht", "--sampler", str(policy), "--episodes", "1",
                                 "--rollouts", "1", "--per-episode", "2", "--workers", "1", "--report-dir", str(tmp_path)])
    assert r.exit_code == 0, r.output
    doc = json.loads((tmp_path / "compute-sensitivity-pusht.json").read_text())
    assert doc["states"] == 2 and (doc["k0"], doc["c0"]) == (10, 4)  # num_inference_steps, n_action_steps
    assert {k: tuple(v) for k, v in doc["cells"].items()} == {"k_min": (1, 4), "base": (10, 4), "k_max": (20, 4),
                                                              "c_min": (10, 1), "c_max": (10, 4)}


def test_the_fast_row_between_queries_is_the_pipelines_row():
    """Between queries a lazy env skips LeRobot's pipeline for the state row; the values are the pipeline's."""
    setup = LeRobotSetup("pusht", "environment_state_agent_pos", [[STATE, 2], [ENV_STATE, 16]], InputSpec(), 2, 10.0)
    plain, lazy = LeRobotSimEnv(setup), LeRobotSimEnv(setup, lazy=True)
    try:
        a, b = plain.reset(HELD_OUT), lazy.reset(HELD_OUT)
        assert np.array_equal(a, b)
        rng = np.random.default_rng(0)
        for t in range(30):
            act = a[:2] + rng.normal(0, 20, 2)
            lazy.want_frames(t % 8 == 7)
            a, b = plain.step(act)[0], lazy.step(act)[0]
            assert np.array_equal(a, b), t
            assert (lazy.processed is not None) == (t % 8 == 7)  # LeRobot's pipeline ran for the query steps only
    finally:
        plain.close()
        lazy.close()


@pytest.mark.slow
def test_the_loop_renders_a_lazy_env_for_its_queries_and_hands_the_policy_real_frames():
    import torch

    from eqrl_offline.sampler.interface import FrozenSampler
    from eqrl_offline.sim.elastic_loop import run_episodes
    from eqrl_offline.sim.lerobot_env import env_config, env_features
    from eqrl_offline.sim.methods import MethodSpec, build_scheduler

    task, key = "metaworld/button-press-topdown-v3", "observation.image"
    shape = env_features(env_config(task, "pixels_agent_pos"))[key]

    class Still(FrozenSampler):  # holds the arm still; keeps the brightest pixel of every frame it is handed
        horizon, action_dim, latent_shape, obs_dim, sampler_id = 8, 4, (8, 4), 4, "still"
        device, input_spec = torch.device("cpu"), InputSpec(images={key: shape})

        def __init__(self):
            super().__init__()
            self.seen: list[int] = []

        def _generate(self, obs, w, k, inputs=None):
            self.seen += [int(f.max()) for f in inputs.images[key]]
            return torch.zeros(len(obs), 8, 4)

    fresh: list[bool] = []

    class Counted(LeRobotSimEnv):
        def _row(self, raw):
            out = super()._row(raw)
            fresh.append(self.frames.fresh)
            return out

    setup = LeRobotSetup(task, "pixels_agent_pos", [[STATE, 4]], InputSpec(images={key: shape}), 4, 80.0)
    sampler = Still()
    res = run_episodes(lambda: Counted(setup, lazy=True), lambda e, s: e.reset(s), sampler,
                       build_scheduler(MethodSpec("fixed:1,8", 1, 8), sampler), [[(0, HELD_OUT)]], 20, log_steps=False)
    assert len(res[0].queries) == 3 and res[0].length == 20  # queries at steps 0, 8 and 16
    assert sum(fresh) == 3 and len(fresh) == 21  # the reset and the steps before queries 2 and 3 rendered; 18 did not
    assert len(sampler.seen) == 3 and min(sampler.seen) > 0  # every frame the policy read was a real render
