"""The frozen sampler interface: determinism given w, K changes the output, NFE counted, checkpoints."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from eqrl_offline.errors import EqrlError
from eqrl_offline.sampler import load_sampler
from eqrl_offline.sampler.flow import (
    FlowConfig,
    Normalizer,
    VelocityNet,
    euler_sample,
    flow_matching_loss,
    load_flow_sampler,
    save_checkpoint,
)


def tiny_flow(tmp_path, latent="tiled"):
    cfg = FlowConfig(obs_dim=5, action_dim=3, horizon=8, latent=latent, hidden=32, layers=1)
    torch.manual_seed(0)
    norm = Normalizer.from_stats({"mean": [0.0] * 5, "std": [1.0] * 5}, {"mean": [0.5, 0.0, -0.5], "std": [2.0, 1.0, 1.0]})
    save_checkpoint(tmp_path, cfg, VelocityNet(cfg), norm)
    return load_flow_sampler(tmp_path)


@pytest.mark.parametrize("latent", ["tiled", "full"])
def test_flow_sampler_deterministic_given_w(tmp_path, latent):
    s = tiny_flow(tmp_path, latent)
    assert s.latent_shape == ((3,) if latent == "tiled" else (8, 3))
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(4, 5)).astype(np.float32)
    w = s.gaussian_latent(rng, 4)
    a, b = s.sample(obs, w, 5), s.sample(obs, w, 5)
    assert a.shape == (4, 8, 3)
    np.testing.assert_array_equal(a, b)
    assert np.abs(a - s.sample(obs, w + 0.5, 5)).max() > 1e-3
    assert np.abs(a - s.sample(obs, w, 1)).max() > 1e-3
    assert s.nfe == 4 * (5 + 5 + 5 + 1) and s.queries == 16


def test_euler_matches_hand_integration():
    cfg = FlowConfig(obs_dim=2, action_dim=1, horizon=2, hidden=8, layers=1)

    class Const(VelocityNet):
        def forward(self, obs_n, tau, x):
            return x * 0 + tau[:, None, None]  # v = tau

    net = Const(cfg)
    x1 = torch.ones(1, 2, 1)
    # x <- x - (1/K) v with tau = 1, 1/2 for K = 2: 1 - 0.5*1 - 0.5*0.5 = 0.25
    out = euler_sample(net, torch.zeros(1, 2), x1, 2)
    torch.testing.assert_close(out, torch.full((1, 2, 1), 0.25))


def test_a_data_predicting_sampler_lands_on_its_chunk_estimate(tmp_path):
    """predict="data": v = (x − Â)/τ, so K = 1 (τ = 1) returns Â(o, 1, ε) and the last of K steps lands on Â;
    its loss is ‖Â − A‖²; the config names it, and a velocity sampler's config stays without the key."""
    cfg = FlowConfig(obs_dim=3, action_dim=2, horizon=4, latent="full", hidden=8, layers=1, predict="data")
    torch.manual_seed(0)
    net = VelocityNet(cfg)
    obs, x = torch.randn(2, 3), torch.randn(2, 4, 2)
    torch.testing.assert_close(euler_sample(net, obs, x, 1), net.head(obs, torch.ones(2), x))
    tau = torch.tensor([0.3, 0.8])
    torch.testing.assert_close(net(obs, tau, x), (x - net.head(obs, tau, x)) / tau[:, None, None])
    act, eps = torch.randn(2, 4, 2), torch.randn(2, 4, 2)
    t = tau[:, None, None]
    want = ((net.head(obs, tau, t * eps + (1 - t) * act) - act) ** 2).mean()
    torch.testing.assert_close(flow_matching_loss(net, obs, act, torch.ones(2, 4, dtype=torch.bool), eps, tau), want)
    norm = Normalizer.from_stats({"mean": [0.0] * 3, "std": [1.0] * 3}, {"mean": [0.0] * 2, "std": [1.0] * 2})
    (tmp_path / "d").mkdir()
    save_checkpoint(tmp_path / "d", cfg, net, norm)
    assert json.loads((tmp_path / "d" / "config.json").read_text())["predict"] == "data"
    s = load_flow_sampler(tmp_path / "d")
    np.testing.assert_allclose(s.sample(obs.numpy(), x.numpy(), 1), net.head(obs, torch.ones(2), x).detach().numpy(),
                               rtol=1e-5, atol=1e-6)
    (tmp_path / "v").mkdir()
    tiny_flow(tmp_path / "v")
    assert "predict" not in json.loads((tmp_path / "v" / "config.json").read_text())
    doc = json.loads((tmp_path / "d" / "config.json").read_text())
    (tmp_path / "d" / "config.json").write_text(json.dumps({**doc, "predict": "noise"}))
    with pytest.raises(EqrlError, match="predict is 'noise'"):
        load_flow_sampler(tmp_path / "d")


def test_tiled_latent_is_repeated_over_the_chunk(tmp_path):
    s = tiny_flow(tmp_path, "tiled")
    from eqrl_offline.sampler.flow import noise_from_latent

    w = torch.tensor([[1.0, 2.0, 3.0]])
    eps = noise_from_latent(w, s.cfg)
    assert eps.shape == (1, 8, 3) and torch.equal(eps[0, 5], w[0])


def test_bad_inputs_are_refused(tmp_path):
    s = tiny_flow(tmp_path)
    with pytest.raises(ValueError, match="K must be >= 1"):
        s.sample(np.zeros((1, 5)), np.zeros((1, 3)), 0)
    with pytest.raises(ValueError, match="expected \\(B, 5\\)"):
        s.sample(np.zeros((1, 4)), np.zeros((1, 3)), 1)


def test_checkpoint_that_does_not_match_its_config_is_refused(tmp_path):
    tiny_flow(tmp_path)
    cfg = json.loads((tmp_path / "config.json").read_text())
    cfg["hidden"] = 64
    (tmp_path / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(EqrlError, match="model.safetensors: tensor 'inp.weight' has shape"):
        load_flow_sampler(tmp_path)
    with pytest.raises(EqrlError, match="config.json is missing"):
        load_sampler(tmp_path / "nothing")


def _tiny_diffusion(scheduler="DDIM"):
    from lerobot.configs.types import FeatureType, PolicyFeature
    from lerobot.policies.diffusion.configuration_diffusion import DiffusionConfig
    from lerobot.policies.diffusion.modeling_diffusion import DiffusionPolicy

    cfg = DiffusionConfig(
        input_features={"observation.state": PolicyFeature(type=FeatureType.STATE, shape=(6,)),
                        "observation.environment_state": PolicyFeature(type=FeatureType.ENV, shape=(3,))},
        output_features={"action": PolicyFeature(type=FeatureType.ACTION, shape=(4,))},
        down_dims=(32, 64), noise_scheduler_type=scheduler, horizon=16, n_action_steps=8, n_obs_steps=2,
        num_inference_steps=10)
    torch.manual_seed(0)
    return DiffusionPolicy(cfg)


def test_lerobot_diffusion_adapter_through_a_saved_folder(tmp_path):
    """A tiny DDIM DiffusionPolicy saved by LeRobot and loaded back as F(o, w, K)."""
    _tiny_diffusion().save_pretrained(tmp_path / "pol")
    with pytest.raises(EqrlError, match="has no policy_preprocessor.json / policy_postprocessor.json"):
        load_sampler(tmp_path / "pol")
    s = load_sampler(tmp_path / "pol", raw_units=True)
    # the diffusion policy's own latent: w is its whole initial noise (horizon 16 x A 4), so w ~ N(0, I) is its sampling
    assert (s.kind, s.horizon, s.action_dim, s.obs_dim, s.latent_shape) == ("diffusion", 8, 4, 9, (16, 4))
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(3, 9)).astype(np.float32)
    w = rng.normal(size=(3, 16, 4)).astype(np.float32)
    a = s.sample(obs, w, 5)
    np.testing.assert_array_equal(a, s.sample(obs, w, 5))
    assert a.shape == (3, 8, 4)
    assert np.abs(a - s.sample(obs, -w, 5)).max() > 1e-3
    assert np.abs(a - s.sample(obs, w, 10)).max() > 1e-3
    assert s.nfe == 3 * (5 + 5 + 5 + 10)


def test_ddpm_diffusion_is_refused_with_the_reason():
    from eqrl_offline.sampler.lerobot_adapters import LeRobotChunkSampler

    with pytest.raises(EqrlError, match="DDPM adds fresh noise"):
        LeRobotChunkSampler(_tiny_diffusion("DDPM"))


def test_policy_kinds_are_named_and_unknown_ones_refused():
    """Which LeRobot policies have an adapter, by type name (the real SmolVLA is tests/test_lerobot_vla.py; π0 and π0.5
    build only at full size, 4 B random parameters, and go through the score path in scripts/check_vla_adapters.py)."""
    from types import SimpleNamespace

    from eqrl_offline.sampler.lerobot_adapters import policy_kind

    for name in ("pi0", "pi05", "smolvla", "diffusion", "PI0"):
        assert policy_kind(SimpleNamespace(name=name, config=None)) == name.lower()
    assert policy_kind(SimpleNamespace(name=None, config=SimpleNamespace(type="smolvla"))) == "smolvla"
    with pytest.raises(EqrlError, match="LeRobot policy type 'act' has no adapter; supported: pi0, pi05, smolvla, diffusion"):
        policy_kind(SimpleNamespace(name="act", config=None))


class _FakePI0:
    """Stands in for PI0Policy's call signature only (the real one cannot be built in CI, see above)."""

    name = "pi0"

    def __init__(self, smol=False):
        from types import SimpleNamespace

        feats = {"observation.state": SimpleNamespace(shape=(6,)), "action": SimpleNamespace(shape=(7,))}
        self.config = SimpleNamespace(chunk_size=10, max_action_dim=32, input_features=feats, output_features=feats,
                                      num_steps=10)
        self.calls = []
        if smol:
            self.name = "smolvla"

    def to(self, device):
        return self

    def eval(self):
        return self

    def predict_action_chunk(self, batch, noise=None, num_steps=None):
        k = num_steps if num_steps is not None else self.config.num_steps
        self.calls.append((tuple(noise.shape), k))
        return noise * 0.1 * k + batch["observation.state"][:, None, :1]


@pytest.mark.parametrize("smol", [False, True])
def test_pi0_style_adapter_tiles_w_and_slices_action_dims(smol):
    from eqrl_offline.sampler.lerobot_adapters import LeRobotChunkSampler

    pol = _FakePI0(smol)
    s = LeRobotChunkSampler(pol)
    assert s.latent_shape == (32,) and s.horizon == 10 and s.action_dim == 7
    w = np.arange(64, dtype=np.float32).reshape(2, 32) / 64
    a = s.sample(np.zeros((2, 6), np.float32), w, 4)
    assert pol.calls == [((2, 10, 32), 4)]
    assert a.shape == (2, 10, 7)
    np.testing.assert_allclose(a[:, 3], w[:, :7] * 0.4, rtol=1e-6)  # every chunk step sees the same w
    if smol:
        assert pol.config.num_steps == 4
