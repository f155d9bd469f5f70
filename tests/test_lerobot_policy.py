"""A folder written by ``lerobot-train`` (DDIM DiffusionPolicy on state + environment state, 2 steps on CPU) as the
frozen sampler: LeRobot's own processors applied, chunks in dataset units, equal to LeRobot's own inference path.

The fixture ``tests/fixtures/lerobot_diffusion_envstate`` (dataset + ``pretrained_model/``) was made by the commands in
``tests/fixtures/lerobot_diffusion_envstate/README.md``; ``test_lerobot_train_folder_loads`` re-makes it."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import polars as pl
import pytest
import torch
from typer.testing import CliRunner

from eqrl_cli.main import app

FIX = Path(__file__).parent / "fixtures" / "lerobot_diffusion_envstate"
POLICY = FIX / "pretrained_model"


@pytest.fixture
def env_store(envstate_store):
    return envstate_store


def lerobot_chunk(obs_row: np.ndarray, noise: torch.Tensor, k: int) -> np.ndarray:
    """LeRobot's own path: its processors around ``select_action`` from a reset policy, popped n_action_steps times."""
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.policies.diffusion.modeling_diffusion import DiffusionPolicy
    from lerobot.policies.factory import make_pre_post_processors

    cfg = PreTrainedConfig.from_pretrained(POLICY, local_files_only=True)
    policy = DiffusionPolicy.from_pretrained(POLICY, config=cfg, local_files_only=True).eval()
    pre, post = make_pre_post_processors(cfg, pretrained_path=str(POLICY))
    policy.diffusion.num_inference_steps = k
    policy.reset()
    obs = {"observation.state": torch.tensor(obs_row[:4], dtype=torch.float32),
           "observation.environment_state": torch.tensor(obs_row[4:], dtype=torch.float32)}
    batch = pre(obs)
    with torch.no_grad():
        acts = [post(policy.select_action(dict(batch), noise=noise)) for _ in range(cfg.n_action_steps)]
    return torch.stack(acts, 1)[0].numpy()


def test_store_keeps_the_environment_state_beside_the_state(env_store):
    from eqrl_offline.data import Store

    st = Store(env_store)
    assert st.state_dim == 7 and st.manifest["obs_parts"] == [["observation.state", 4], ["observation.environment_state", 3]]
    ep0 = st.states()[:24]
    assert np.allclose(ep0[:, 4:], ep0[0, 4:])  # the goal (environment state) is constant within an episode


def test_sampler_chunk_equals_lerobot_own_path_in_dataset_units(env_store):
    from eqrl_offline.data import Store
    from eqrl_offline.sampler import load_sampler

    st = Store(env_store)
    smp = load_sampler(POLICY)
    assert (smp.kind, smp.obs_dim, smp.action_dim, smp.horizon, smp.latent_shape) == ("diffusion", 7, 2, 4, (8, 2))
    rng = np.random.default_rng(3)
    for row in (0, 30, 57):
        w = rng.standard_normal((1, 8, 2)).astype(np.float32)
        for k in (2, 5):
            ours = smp.sample(st.states()[[row]], w, k)[0]
            theirs = lerobot_chunk(st.states()[row], smp.full_noise(torch.as_tensor(w)), k)
            np.testing.assert_allclose(ours, theirs, rtol=1e-5, atol=1e-6)
    # dataset units: the policy was trained on actions in [0.5 + 2 (goal - state)]; its (random-ish) output after the
    # unnormalizer spans the dataset's action range, not [-1, 1] of the normalized space
    lo, hi = st.stats("action")["min"], st.stats("action")["max"]
    chunk = smp.sample(st.states()[:64], np.zeros((64, 8, 2), np.float32), 5)
    assert chunk.min() >= lo.min() - (hi - lo).max() and chunk.max() <= hi.max() + (hi - lo).max()
    assert not np.allclose(chunk, np.clip(chunk, -1, 1))


def test_eqrl_score_on_the_lerobot_folder_matches_lerobot_own_chunks(env_store, tmp_path):
    """The mse that `eqrl score` writes for (row, K, C, draw) is that of LeRobot's own chunk for the same w."""
    from eqrl_offline.data import Store
    from eqrl_offline.proxy.metrics import per_step_error
    from eqrl_offline.sampler import load_sampler

    out = tmp_path / "s.parquet"
    r = CliRunner().invoke(app, ["score", str(env_store), "--sampler", str(POLICY), "--out", str(out), "--k", "3",
                                 "--c", "2,4", "--draws", "2", "--stride", "12", "--seed", "4"])
    assert r.exit_code == 0, r.output
    st, smp = Store(env_store), load_sampler(POLICY)
    t = pl.read_parquet(out)
    std = st.stats("action")["std"].clip(1e-6)
    checked = 0
    for row in t["row"].unique().to_list()[:3]:
        w = np.random.default_rng([4, int(row)]).standard_normal((2, 8, 2)).astype(np.float32)
        win = st.chunk_windows(np.array([row]), smp.horizon)
        for draw in range(2):
            chunk = lerobot_chunk(st.states()[row], smp.full_noise(torch.as_tensor(w[draw:draw + 1])), 3)
            e = per_step_error(chunk[None], win.actions, std, np.arange(2))[0]
            for c in (2, 4):
                valid = win.mask[0, :c]
                want = float(e[:c][valid].mean())
                got = t.filter((pl.col("row") == row) & (pl.col("K") == 3) & (pl.col("C") == c) & (pl.col("seed") == draw))["mse"][0]
                assert got == pytest.approx(want, rel=1e-4, abs=1e-6)
                checked += 1
    assert checked == 12


def test_a_folder_without_processors_is_refused_unless_raw_units(env_store, tmp_path):
    bare = tmp_path / "bare"
    shutil.copytree(POLICY, bare)
    for f in bare.glob("policy_*"):
        f.unlink()
    args = ["score", str(env_store), "--sampler", str(bare), "--out", str(tmp_path / "s.parquet"), "--k", "2", "--c", "2",
            "--stride", "20"]
    r = CliRunner().invoke(app, args)
    assert r.exit_code == 2 and "has no policy_preprocessor.json" in r.output and "--raw-units" in r.output
    assert len(r.output.strip().splitlines()) == 1
    r = CliRunner().invoke(app, [*args, "--raw-units"])
    assert r.exit_code == 0, r.output


def test_train_offline_and_eval_refuse_a_store_of_another_observation_size(store3, tmp_path):
    r = CliRunner().invoke(app, ["train-offline", str(store3), "--sampler", str(POLICY), "--out", str(tmp_path / "ad"),
                                 "--steps", "5"])
    assert r.exit_code == 2 and "observation dim 7, store" in r.output and "has 39" in r.output


@pytest.mark.slow
def test_lerobot_train_folder_loads(tmp_path):
    """`lerobot-train` itself (2 steps, CPU) writes a folder that loads as a sampler with both processors."""
    from eqrl_offline.sampler import load_sampler

    cmd = [str(Path(sys.executable).with_name("lerobot-train")), f"--dataset.root={FIX / 'dataset'}",
           "--dataset.repo_id=local/envstate", "--policy.type=diffusion", "--policy.noise_scheduler_type=DDIM",
           "--policy.pretrained_backbone_weights=null", "--policy.crop_shape=null", "--policy.device=cpu",
           "--policy.push_to_hub=false", "--wandb.enable=false", "--num_workers=0", f"--output_dir={tmp_path / 'out'}",
           "--steps=2", "--batch_size=4", "--save_freq=2", "--policy.down_dims=[16,32]", "--policy.horizon=8",
           "--policy.n_action_steps=4", "--policy.n_obs_steps=2", "--policy.diffusion_step_embed_dim=16",
           "--policy.num_train_timesteps=20", "--policy.num_inference_steps=10"]
    if not Path(cmd[0]).exists():
        pytest.skip("lerobot-train is not installed (the 'training' extra)")
    r = subprocess.run(cmd, capture_output=True, text=True, env={"HF_HUB_OFFLINE": "1", "PATH": "/usr/bin:/bin"})
    assert r.returncode == 0, r.stderr[-2000:]
    folder = tmp_path / "out" / "checkpoints" / "000002" / "pretrained_model"
    s = load_sampler(folder)
    assert s.preprocessor is not None and s.postprocessor is not None and s.obs_dim == 7
    assert s.latent_shape == (8, 2)  # its whole initial noise: horizon 8 x A 2
    assert s.sample(np.zeros((2, 7), np.float32), np.zeros((2, 8, 2), np.float32), 3).shape == (2, 4, 2)


def test_the_sampler_id_names_the_latent_convention():
    """Scores or adaptors made in the tiled latent are not taken for the full one's (the id differs)."""
    from eqrl_offline.sampler.lerobot_adapters import load_lerobot_sampler

    full, tiled = load_lerobot_sampler(POLICY), load_lerobot_sampler(POLICY, latent="tiled")
    assert full.sampler_id.endswith("+full") and tiled.sampler_id.endswith("+tiled")
    assert full.sampler_id.rsplit("+", 1)[0] == tiled.sampler_id.rsplit("+", 1)[0]
    assert (full.latent_shape, tiled.latent_shape) == ((8, 2), (2,))
