"""Training-free peers (eqrl/peers.py): BID's coherence pick and AAC's chunk length on a hand-made sampler whose
spread across samples is known, and their NFE accounting through the elastic loop and the eval summary."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from eqrl_offline.eqrl.peers import (
    AacSchedule,
    BidSchedule,
    DvacSchedule,
    agreement_length,
    backward_coherence,
)
from eqrl_offline.sampler.interface import FrozenSampler
from eqrl_offline.sim.elastic_loop import run_episodes
from eqrl_offline.sim.methods import build_scheduler, parse_method
from eqrl_offline.sim.summary import summarize


class SpreadSampler(FrozenSampler):
    """a[t] = 0 for t < AGREE (every sample agrees), w (the latent, one number) for t >= AGREE: the across-sample
    variance is 0 before step AGREE and Var(w) = 1 from it."""

    AGREE = 12

    def __init__(self, horizon: int = 30):
        super().__init__()
        self.horizon, self.action_dim, self.obs_dim, self.latent_shape = horizon, 1, 1, (1,)
        self.sampler_id, self.device = "spread", torch.device("cpu")

    def _generate(self, obs, w, k):
        t = torch.arange(self.horizon, dtype=torch.float32)
        return (t[None, :, None] >= self.AGREE).float() * w[:, None, :]


class Line:
    """An env whose observation is 0 forever and that never succeeds (episodes end at max_steps)."""

    def step(self, a):
        return np.zeros(1), 0.0, False, False, {}

    def close(self):
        pass


def test_agreement_length_is_where_the_samples_start_to_differ():
    chunks = np.zeros((2, 4, 10, 1))
    chunks[0, :, 6:, 0] = np.arange(4)[:, None]  # env 0 disagrees from step 6
    assert agreement_length(chunks, tau=0.1).tolist() == [6, 10]  # env 1 agrees throughout


def test_backward_coherence_prefers_the_sample_that_continues_the_plan():
    chunks = np.zeros((1, 3, 5, 2))
    chunks[0, 1] += 1.0
    chunks[0, 2] += 0.2
    rem = np.full((3, 2), 0.25)  # the previous chunk left 3 planned actions at 0.25
    cost = backward_coherence(chunks, [rem])
    assert cost.argmin() == 2 and cost[0, 0] == pytest.approx(3 * 2 * 0.25 ** 2)
    assert backward_coherence(chunks, [None]).tolist() == [[0.0, 0.0, 0.0]]  # nothing planned yet


def test_aac_and_bid_through_the_loop_spend_n_times_k_and_pick_as_specified():
    s = SpreadSampler()
    waves = [[(0, 0), (1, 1)]]
    aac = build_scheduler(parse_method("aac:8,3,0.01,2,25"), s)  # Var of 8 N(0, 1) draws < 0.01: p ~ 1e-6
    assert isinstance(aac, AacSchedule)
    res = run_episodes(lambda: Line(), lambda env, seed: np.zeros(1), s, aac, waves, max_steps=60, log_steps=False)
    for r in res:
        assert {q["C"] for q in r.queries} == {SpreadSampler.AGREE}  # the samples agree for 12 steps
        assert {q["nfe"] for q in r.queries} == {24} and r.sum_nfe == 24 * len(r.queries)
    summary = summarize(res, fps=10.0)
    assert summary["rel_nfe"] == pytest.approx(24 / 12)  # N·K / C = 8·3 / 12
    bid = build_scheduler(parse_method("bid:3,2,5"), s)
    assert isinstance(bid, BidSchedule)
    res = run_episodes(lambda: Line(), lambda env, seed: np.zeros(1), s, bid, waves, max_steps=20, log_steps=False)
    for r in res:
        assert [q["C"] for q in r.queries] == [5, 5, 5, 5] and {q["nfe"] for q in r.queries} == {6}
        for q in r.queries:  # every executed chunk is one of the sampler's (zeros before step 12)
            assert np.allclose(q["plan"][:SpreadSampler.AGREE], 0.0)
    assert summarize(res, fps=10.0)["rel_nfe"] == pytest.approx(6 / 5)


def test_bid_picks_the_coherent_sample_among_its_draws():
    s = SpreadSampler()
    bid = BidSchedule(8, 2, 5, sampler=s)
    obs = np.zeros((8, 1), np.float32)
    d = bid.decide(obs, np.random.default_rng(0))
    chunks = s.sample(obs, d.w, 2).reshape(1, 8, s.horizon, 1)
    rem = chunks[0, 5, 5:]  # as if sample 5 had been planned before, shifted by C = 5
    target = np.concatenate([rem, np.zeros((5, 1))])
    pick, c = bid.pick(chunks, [target[: s.horizon - 5]])
    costs = [((chunks[0, b, : s.horizon - 5] - target[: s.horizon - 5]) ** 2).sum() for b in range(8)]
    assert pick[0] == int(np.argmin(costs)) and c.tolist() == [5]


def test_peer_methods_refuse_bad_knobs():
    from eqrl_offline.errors import EqrlError

    for bad in ("bid:1,10,5", "bid:4,10", "aac:4,10,0", "aac:4,10,x", "aac:4,10,0.1,20,5"):
        with pytest.raises(EqrlError, match="is not of the form"):
            parse_method(bad)


class TraceSampler(SpreadSampler):
    """SpreadSampler's chunk, and at denoising step i the clean estimate Â_i[t] = 0 for t < AGREE and i for t >= AGREE:
    the last M steps agree on the first AGREE actions and differ (variance > 0) from there."""

    supports_trace = True

    def _generate_trace(self, obs, w, k, inputs=None):
        t = torch.arange(self.horizon, dtype=torch.float32)
        later = (t[None, None, :, None] >= self.AGREE).float()
        est = later * torch.arange(k, dtype=torch.float32)[None, :, None, None].expand(len(obs), k, self.horizon, 1)
        return self._generate(obs, w, k), est


def test_dvac_executes_while_the_last_denoising_steps_agree_and_spends_k():
    s = TraceSampler()
    dvac = build_scheduler(parse_method("dvac:4,3,0.01,2,25"), s)
    assert isinstance(dvac, DvacSchedule)
    res = run_episodes(lambda: Line(), lambda env, seed: np.zeros(1), s, dvac, [[(0, 0), (1, 1)]], max_steps=36,
                       log_steps=False)
    for r in res:
        assert [q["C"] for q in r.queries] == [12, 12, 12] and {q["nfe"] for q in r.queries} == {4}
    assert summarize(res, fps=10.0)["rel_nfe"] == pytest.approx(4 / 12)
    # the knob: a threshold above the variance of {1, 2, 3} (2/3) executes up to C_max
    assert DvacSchedule(4, 3, 1.0, 2, 25, sampler=s).chunk_length(s.sample_trace(np.zeros((1, 1)), np.zeros((1, 1)), 4)[1]).tolist() == [25]
    # C_min holds when the steps disagree from the first action
    est = np.random.default_rng(0).standard_normal((2, 4, 30, 1))
    assert DvacSchedule(4, 2, 1e-6, 3, 25).chunk_length(est).tolist() == [3, 3]


def test_dvac_is_refused_for_a_sampler_without_denoising_steps_and_for_bad_knobs():
    from eqrl_offline.errors import EqrlError
    from eqrl_offline.sim.methods import check_methods

    with pytest.raises(EqrlError, match="does not expose"):
        check_methods([parse_method("dvac:4,3,0.01,5,25")], SpreadSampler())
    check_methods([parse_method("dvac:4,3,0.01,5,25")], TraceSampler())
    for bad in ("dvac:4,1,0.01", "dvac:2,3,0.01", "dvac:4,3,0", "dvac:4,3", "dvac:4,3,0.1,20,5"):
        with pytest.raises(EqrlError, match="is not of the form"):
            parse_method(bad)


def test_the_flow_samplers_denoising_trace_ends_at_its_chunk():
    from pathlib import Path

    from eqrl_offline.sampler.flow import load_flow_sampler

    s = load_flow_sampler(Path(__file__).resolve().parents[1] / "models" / "reach-wall-strict-v3-full")
    rng = np.random.default_rng(0)
    obs = rng.standard_normal((3, s.obs_dim)).astype(np.float32)
    w = s.gaussian_latent(rng, 3)
    chunk = s.sample(obs, w, 5)
    nfe = s.nfe
    same, est = s.sample_trace(obs, w, 5)
    assert est.shape == (3, 5, s.horizon, s.action_dim) and s.nfe == 2 * nfe  # the same K NFE per row
    assert np.array_equal(same, chunk) and np.allclose(est[:, -1], chunk, atol=1e-5)
    # the estimates move: the first step's clean estimate is not the chunk
    assert np.abs(est[:, 0] - chunk).max() > 1e-3


def test_the_peers_offline_signals_are_the_spreads_they_read():
    from eqrl_offline.analysis.peer_signals import peer_signals

    s = TraceSampler()
    states = np.zeros((5, 1), np.float32)
    sig = peer_signals(s, states, k0=4, c0=24, samples=4, last=3, seed=0)
    # DVAC: the last 3 of 4 steps' estimates are 1, 2, 3 from step 12 on (variance 2/3), 0 before: mean over 24 steps
    assert sig["dvac_var"] == pytest.approx(np.full(5, (2 / 3) * 12 / 24))
    # AAC: the samples agree for 12 steps, then differ by their latent (a positive spread)
    assert (sig["aac_spread"] > 0).all() and "classifier_K" not in sig
    # within the agreeing prefix both signals are exactly 0
    short = peer_signals(s, states, k0=4, c0=10)
    assert (short["aac_spread"] == 0).all() and (short["dvac_var"] == 0).all()
    assert "dvac_var" not in peer_signals(SpreadSampler(), states, k0=4, c0=24)  # no trace, no DVAC signal


class _PointMassFlow(torch.nn.Module):
    """The velocity of a flow onto one chunk ``a`` in openpi's convention (x_t = t·noise + (1 − t)·a, so
    v = (x_t − a) / t), called the way π0 / SmolVLA call theirs: ``euler_integrate`` over ``self.denoise_step``."""

    def __init__(self, a: torch.Tensor):
        super().__init__()
        self.register_buffer("a", a)

    def denoise_step(self, prefix_pad_masks, past_key_values, x_t, timestep):
        return (x_t - self.a) / timestep.view(-1, 1, 1)

    def sample_actions(self, noise, num_steps):
        from lerobot.policies.common.flow_matching import euler_integrate

        return euler_integrate(lambda x, t: self.denoise_step(prefix_pad_masks=None, past_key_values=None, x_t=x,
                                                              timestep=t), noise, num_steps)


class _TinyPi0(torch.nn.Module):
    name = "pi0"

    def __init__(self, a: torch.Tensor):
        from types import SimpleNamespace

        from lerobot.configs.types import FeatureType, PolicyFeature

        super().__init__()
        self.model = _PointMassFlow(a)
        self.config = SimpleNamespace(
            chunk_size=a.shape[1], max_action_dim=a.shape[2], image_features={},
            output_features={"action": PolicyFeature(type=FeatureType.ACTION, shape=(2,))},
            input_features={"observation.state": PolicyFeature(type=FeatureType.STATE, shape=(3,))})

    def predict_action_chunk(self, batch, noise, num_steps):
        return self.model.sample_actions(noise, num_steps)


def test_a_pi0_style_sampler_exposes_its_clean_estimates_and_dvac_reads_them():
    from eqrl_offline.sampler.lerobot_adapters import LeRobotChunkSampler

    a = torch.randn(1, 6, 4, generator=torch.Generator().manual_seed(0))
    s = LeRobotChunkSampler(_TinyPi0(a), latent="full")
    assert s.supports_trace and s.latent_shape == (6, 4)
    w = np.random.default_rng(1).standard_normal((2, 6, 4)).astype(np.float32)
    obs = np.zeros((2, 3), np.float32)
    chunk, est = s.sample_trace(obs, w, 5)
    # one estimate per Euler step, each x_t − t·v = a exactly (a point mass has no variance), the last the chunk;
    # in action units: the first 2 of the 4 padded action dims
    assert est.shape == (2, 5, 6, 2) and chunk.shape == (2, 6, 2)
    np.testing.assert_allclose(est, np.broadcast_to(a[:, :, :2].numpy(), est.shape), atol=1e-5)
    np.testing.assert_allclose(est[:, -1], chunk, atol=1e-6)
    np.testing.assert_allclose(chunk, s.sample(obs, w, 5), atol=1e-6)  # the same chunk as without the trace
    assert "denoise_step" not in s.policy.model.__dict__  # the model's own method again
    assert s.nfe == 20 and DvacSchedule(5, 3, 1e-6, 2, 6, sampler=s).chunk_length(est).tolist() == [6, 6]
