"""Image-conditioned LeRobot policies end to end: DDIM DiffusionPolicy folders written by ``lerobot-train`` itself
(2 steps, CPU, inside the tests: the ResNet-18 backbone makes a folder of 45 MB, too big to commit).

* on the v3.0 video fixture (``observation.images.front``, AV1 video): the store's decoded frames are LeRobot's own,
  and the chunk ``eqrl score`` generates for (o, w, K) equals LeRobot's own path (``LeRobotDataset`` item, its
  processors, ``select_action``) given the same noise and K; train-offline and viz run with it;
* on a Meta-World dataset recorded with ``--camera corner2 --state-dims 4``: ``eval --sim`` renders the camera the
  policy expects, the same frames as the recording for the same state.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import polars as pl
import pytest
import torch
from typer.testing import CliRunner

from eqrl_cli.main import app
from lerobot_checks import assert_scored_mse_is_the_chunks, lerobot_train

pytestmark = pytest.mark.slow
FIX = Path(__file__).parent / "fixtures"
FRONT = "observation.images.front"


@pytest.fixture(scope="module")
def video(tmp_path_factory):
    """(dataset root, store, policy folder) of an image policy trained on the v3.0 video fixture."""
    tmp = tmp_path_factory.mktemp("video")
    root = tmp / "dataset"
    shutil.copytree(FIX / "lerobot_v30_video", root)
    policy = lerobot_train(root, tmp / "train", n_obs_steps=2)
    r = CliRunner().invoke(app, ["ingest", str(root), "--out", str(tmp / "store")])
    assert r.exit_code == 0, r.output
    return root, tmp / "store", policy


def lerobot_chunk(root: Path, policy_dir: Path, index: int, noise: torch.Tensor, k: int) -> np.ndarray:
    """LeRobot's own path: the dataset item as LeRobotDataset decodes it, its processors, ``select_action`` from a
    reset policy popped n_action_steps times."""
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.policies.diffusion.modeling_diffusion import DiffusionPolicy
    from lerobot.policies.factory import make_pre_post_processors

    cfg = PreTrainedConfig.from_pretrained(policy_dir, local_files_only=True)
    policy = DiffusionPolicy.from_pretrained(policy_dir, config=cfg, local_files_only=True).eval()
    pre, post = make_pre_post_processors(cfg, pretrained_path=str(policy_dir))
    item = LeRobotDataset("local/images", root=root, video_backend="pyav")[index]
    obs = {k: v for k, v in item.items() if k.startswith("observation.")}
    policy.diffusion.num_inference_steps = k
    policy.reset()
    batch = pre({**obs, "task": item["task"]})
    with torch.no_grad():
        acts = [post(policy.select_action(dict(batch), noise=noise)) for _ in range(cfg.n_action_steps)]
    return torch.stack(acts, 1)[0].numpy()


def test_store_frames_are_lerobot_own_decoded_frames(video):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from eqrl_offline.data import Store

    root, store, _ = video
    st = Store(store)
    assert st.media[FRONT]["storage"] == "video" and st.media[FRONT]["shape"] == [3, 48, 64]
    ds = LeRobotDataset("local/images", root=root, video_backend="pyav")
    rows = np.array([0, 11, 12, 28, 29, 37])  # first and last frames of every episode
    ours = st.frames_of(FRONT, rows)
    for i, r in enumerate(rows):
        theirs = ds[int(r)][FRONT].numpy()
        np.testing.assert_array_equal(ours[i].astype(np.float32) / 255, theirs)
    # the fixture's frames are flat grey levels (10 i) mod 255 in frame i of an episode (AV1: within 1)
    fi = st.frames["frame_index"].to_numpy()[rows]
    assert np.abs(ours.reshape(len(rows), -1).mean(1) - (10 * fi) % 255).max() <= 1.5
    assert st.tasks_of(rows) == [ds[int(r)]["task"] for r in rows]


def test_image_policy_chunk_equals_lerobot_own_path(video):
    from eqrl_offline.data import Store
    from eqrl_offline.sampler import load_sampler

    root, store, policy = video
    st, smp = Store(store), load_sampler(policy)
    assert smp.input_spec.images == {FRONT: (3, 48, 64)} and not smp.input_spec.task
    rng = np.random.default_rng(5)
    for row in (0, 15, 37):
        w = rng.standard_normal((1, 8, 7)).astype(np.float32)
        for k in (2, 5):
            ours = smp.sample(st.states()[[row]], w, k, st.inputs(np.array([row]), smp.input_spec))[0]
            theirs = lerobot_chunk(root, policy, row, smp.full_noise(torch.as_tensor(w)), k)
            np.testing.assert_allclose(ours, theirs, rtol=1e-5, atol=1e-5)
    # the frames matter: the same state and noise with another frame give another chunk
    w = rng.standard_normal((1, 8, 7)).astype(np.float32)
    a = smp.sample(st.states()[[3]], w, 3, st.inputs(np.array([3]), smp.input_spec))
    b = smp.sample(st.states()[[3]], w, 3, st.inputs(np.array([9]), smp.input_spec))
    assert np.abs(a - b).max() > 1e-4


def test_score_train_offline_and_viz_run_the_image_policy(video, tmp_path):
    from eqrl_offline.sampler import load_sampler
    from eqrl_offline.viz.readback import read_scalars, verify

    root, store, policy = video
    out = tmp_path / "s.parquet"
    r = CliRunner().invoke(app, ["score", str(store), "--sampler", str(policy), "--out", str(out), "--k", "3",
                                 "--c", "2,4", "--draws", "2", "--stride", "6", "--seed", "4"])
    assert r.exit_code == 0, r.output
    assert_scored_mse_is_the_chunks(out, store, load_sampler(policy),
                                    lambda row, noise, k: lerobot_chunk(root, policy, row, noise, k), k=3, c=4, seed=4)

    ad = tmp_path / "ad"
    sets = ["k0=5", "k_min=2", "k_max=10", "c0=2", "c_min=1", "c_max=4", "nfe_lower=1", "nfe_upper=3", "nfe_upper_anneal=3",
            "warmup_queries=8", "batch=8", "episodes_per_collection=2", "grad_steps_per_collection=2"]
    r = CliRunner().invoke(app, ["train-offline", str(store), "--sampler", str(policy), "--out", str(ad), "--steps", "6",
                                 *[a for kv in sets for a in ("--set", kv)]])
    assert r.exit_code == 0, r.output
    assert json.loads((ad / "config.json").read_text())["eqrl"]["train_steps"] == 6
    assert (ad / "adaptor.safetensors").is_file()
    rrd = tmp_path / "t.rrd"
    r = CliRunner().invoke(app, ["viz", "trajectory", str(store), "--episode", "1", "--adaptor", str(ad),
                                 "--sampler", str(policy), "--out", str(rrd)])
    assert r.exit_code == 0, r.output
    verify(rrd)
    logged = read_scalars(rrd)
    assert "/ad/schedule/K" in logged and "/ad/camera/front" in logged  # the video's frames are shown too


def _dataset_with_front(root: Path, size: tuple[int, int]) -> Path:
    """A v3.0 dataset (LeRobot's writer) with the video fixture's state / action sizes and an embedded
    ``observation.images.front`` of another size."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    feats = {"observation.state": {"dtype": "float32", "shape": (7,), "names": None},
             "action": {"dtype": "float32", "shape": (7,), "names": None},
             FRONT: {"dtype": "image", "shape": (*size, 3), "names": ["height", "width", "channels"]}}
    ds = LeRobotDataset.create(repo_id="local/front", fps=20, features=feats, root=root, use_videos=False)
    rng = np.random.default_rng(0)
    for _ in range(6):
        ds.add_frame({"observation.state": rng.standard_normal(7).astype(np.float32),
                      "action": rng.standard_normal(7).astype(np.float32),
                      FRONT: rng.integers(0, 255, (*size, 3), dtype=np.uint8), "task": "t"})
    ds.save_episode()
    ds.finalize()
    return root


def test_frames_are_resized_when_they_can_be_and_refused_when_not(video, tmp_path):
    _, _, policy = video
    for size, ok in (((24, 32), True), ((32, 32), False)):
        root = _dataset_with_front(tmp_path / f"d{size[0]}x{size[1]}", size)
        store = tmp_path / f"st{size[0]}x{size[1]}"
        assert CliRunner().invoke(app, ["ingest", str(root), "--out", str(store)]).exit_code == 0
        r = CliRunner().invoke(app, ["score", str(store), "--sampler", str(policy), "--out", str(tmp_path / f"s{size[0]}.parquet"),
                                     "--k", "2", "--c", "2", "--stride", "3"])
        if ok:  # 24x32 -> 48x64: the same aspect ratio, resized
            assert r.exit_code == 0, r.output
        else:
            assert r.exit_code == 2 and len(r.output.strip().splitlines()) == 1, r.output
            assert "observation.images.front frames are 3x32x32" in r.output and "3x48x64" in r.output
            assert not (tmp_path / f"s{size[0]}.parquet").exists()


def test_a_camera_the_store_lacks_is_refused_naming_both(video, tmp_path, v21):
    _, _, policy = video
    store = tmp_path / "st21"
    assert CliRunner().invoke(app, ["ingest", str(v21), "--out", str(store)]).exit_code == 0
    for verb in (["score", str(store), "--out", str(tmp_path / "s.parquet"), "--k", "2", "--c", "2"],
                 ["train-offline", str(store), "--out", str(tmp_path / "ad"), "--steps", "3"]):
        r = CliRunner().invoke(app, [*verb, "--sampler", str(policy)])
        assert r.exit_code == 2 and len(r.output.strip().splitlines()) == 1, r.output
        assert "needs image feature 'observation.images.front'" in r.output and "observation.images.wrist" in r.output


# ---- in the simulator: rendered cameras -------------------------------------------------------------------------
@pytest.fixture(scope="module")
def camera_policy(tmp_path_factory):
    """A reach-wall dataset recorded with the corner2 camera (64x64) and the observation split 4 | 35, and an image
    policy trained on it by lerobot-train."""
    tmp = tmp_path_factory.mktemp("cam")
    root = tmp / "mw"
    r = CliRunner().invoke(app, ["record", "--sim", "metaworld:reach-wall-strict", "--episodes", "2", "--out", str(root),
                                 "--camera", "corner2", "--image-size", "64", "--state-dims", "4", "--max-steps", "40",
                                 "--keep-failures"])
    assert r.exit_code == 0, r.output
    return root, lerobot_train(root, tmp / "train", n_obs_steps=1)


def test_eval_renders_the_recorded_camera_for_the_policy(camera_policy, tmp_path):
    from eqrl_offline.data import Store
    from eqrl_offline.sampler import load_sampler
    from eqrl_offline.sim.evaluate import sim_profile

    root, policy = camera_policy
    smp = load_sampler(policy)
    assert smp.input_spec.images == {"observation.images.corner2": (3, 64, 64)} and smp.obs_dim == 39
    store = tmp_path / "store"
    assert CliRunner().invoke(app, ["ingest", str(root), "--out", str(store)]).exit_code == 0
    st = Store(store)
    # the same state renders the same frame as the recording: episode 0 was recorded from env seed 0
    prof = sim_profile("metaworld", "reach-wall-strict-v3", smp.input_spec, {})
    env = prof.make_env()
    try:
        obs = prof.reset(env, 0)
        np.testing.assert_allclose(st.states()[0], obs.astype(np.float32), atol=1e-6)  # [state (4), environment (35)]
        np.testing.assert_array_equal(env.policy_inputs().images["observation.images.corner2"][0],
                                      st.frames_of("observation.images.corner2", np.array([0]))[0])
    finally:
        env.close()
    out = tmp_path / "ev"
    r = CliRunner().invoke(app, ["eval", "--sim", "metaworld:reach-wall-strict", "--sampler", str(policy), "--method",
                                 "fixed:2,4", "--episodes", "2", "--max-steps", "12", "--envs", "2", "--out", str(out),
                                 "--camera", "observation.images.corner2=corner2"])
    assert r.exit_code == 0, r.output
    doc = json.loads((out / "summary.json").read_text())
    assert doc["info"]["cameras"] == {"observation.images.corner2": "corner2"} and doc["episodes_finished"] == 2
    q = pl.read_parquet(out / "queries.parquet")
    assert q.height == 2 * 3 and set(q["K"].to_list()) == {2}  # 12 steps in chunks of C = 4, per episode


def test_eval_refuses_a_camera_the_scene_or_the_policy_lacks(camera_policy, tmp_path):
    _, policy = camera_policy
    base = ["eval", "--sim", "metaworld:reach-wall-strict", "--sampler", str(policy), "--method", "fixed:2,4",
            "--episodes", "1", "--out", str(tmp_path / "ev")]
    for extra, want in ((["--camera", "observation.images.corner2=nosuchcam"], "has no camera 'nosuchcam'"),
                        (["--camera", "observation.images.top=corner"], "'observation.images.top' is not an image feature"),
                        (["--camera", "=corner2"], "is not [FEATURE=]CAMERA")):
        r = CliRunner().invoke(app, [*base, *extra])
        errors = [ln for ln in r.output.splitlines() if ln.startswith("error:")]  # the progress bar may show first
        assert r.exit_code == 2 and len(errors) == 1 and want in errors[0], r.output
        assert not (tmp_path / "ev").exists()
