"""Every EQRL equation as a function, checked against the paper's definitions."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from eqrl_offline.eqrl import schedule as S
from eqrl_offline.eqrl.budget import band_cost, budget_rewards, episode_nfe, upper_band
from eqrl_offline.eqrl.config import PRESETS, build_config, matched_schedule
from eqrl_offline.errors import EqrlError


def cfg_for(**kw):
    return build_config("paper-offline-real", overrides=[f"{k}={v}" for k, v in kw.items()])


@st.composite
def schedules(draw):
    k_min = draw(st.integers(1, 10))
    k0 = draw(st.integers(k_min, k_min + 10))
    k_max = draw(st.integers(k0, k0 + 10))
    c_min = draw(st.integers(1, 20))
    c0 = draw(st.integers(c_min, c_min + 20))
    c_max = draw(st.integers(c0, c0 + 20))
    # any bounds: most cannot meet the preset's NFE band, so the budget is off (these tests are about the priors)
    return cfg_for(k_min=k_min, k0=k0, k_max=k_max, c_min=c_min, c0=c0, c_max=c_max, use_budget=False)


@settings(max_examples=60, deadline=None)
@given(schedules(), st.lists(st.floats(-1, 1), min_size=2, max_size=20))
def test_priors_monotone_and_anchored(cfg, svals):
    s = torch.tensor(sorted(svals))
    kp, cp = S.step_prior(s, cfg), S.chunk_prior(s, cfg)
    assert torch.all(kp[1:] >= kp[:-1] - 1e-5)  # K^p non-decreasing in s
    assert torch.all(cp[1:] <= cp[:-1] + 1e-5)  # C^p non-increasing in s
    ends = torch.tensor([-1.0, 0.0, 1.0])
    assert S.step_prior(ends, cfg).tolist() == pytest.approx([cfg.k_min, cfg.k0, cfg.k_max])
    assert S.chunk_prior(ends, cfg).tolist() == pytest.approx([cfg.c_max, cfg.c0, cfg.c_min])


def test_prior_values_paper_table1():
    cfg = build_config("paper-offline-real")  # (10, 20), K in [5, 15], C in [10, 30]
    s = torch.tensor([0.5, -0.5])
    assert S.step_prior(s, cfg).tolist() == pytest.approx([12.5, 7.5])
    assert S.chunk_prior(s, cfg).tolist() == pytest.approx([15.0, 25.0])


def test_residuals_and_final_schedule():
    cfg = build_config("paper-offline-real", overrides=["residual_authority=0.5", "schedule_gate=1.0"])
    dk, dc = S.residuals(torch.tensor([1.0, -1.0]), torch.tensor([1.0, 0.0]), cfg)
    assert dk.tolist() == [5.0, -5.0] and dc.tolist() == [10.0, 0.0]
    k_hat, c_hat = S.continuous_schedule(torch.tensor([0.0, 1.0]), torch.tensor([1.0, 1.0]), torch.tensor([1.0, -1.0]), cfg)
    assert k_hat.tolist() == pytest.approx([12.5, 15.0])  # 10 + 0.5*5, then 15 + 2.5 clipped to Kmax
    assert c_hat.tolist() == pytest.approx([25.0, 10.0])  # 20 + 0.5*10; 10 - 5 clipped to Cmin
    k, c = S.execute(torch.tensor([7.4, 7.6]), torch.tensor([10.49, 31.0]), cfg)
    assert k.tolist() == [7, 8] and c.tolist() == [10, 30]
    gated = build_config("paper-offline-real", overrides=["schedule_gate=0.0"])
    k_hat, _ = S.continuous_schedule(torch.tensor([0.0]), torch.tensor([1.0]), torch.tensor([1.0]), gated)
    assert k_hat.tolist() == [10.0]  # g = 0: the prior alone


def test_normalized_coordinates_and_allocation():
    cfg = build_config("paper-offline-real")
    assert S.normalize_k(torch.tensor([5.0, 10.0, 15.0]), cfg).tolist() == [-1.0, 0.0, 1.0]
    assert S.normalize_c(torch.tensor([10.0, 20.0, 30.0]), cfg).tolist() == [-1.0, 0.0, 1.0]
    a = S.allocation(torch.tensor([1.0, -1.0, 0.0]), torch.tensor([-1.0, 1.0, 0.0]))
    assert a.tolist() == [1.0, -1.0, 0.0]


def test_centered_rank_and_signal():
    d = torch.tensor([3.0, 1.0, 2.0, 10.0])
    assert S.centered_rank(d).tolist() == pytest.approx([1 / 3, -1.0, -1 / 3, 1.0])
    cfg = build_config("paper-offline-real")  # rank_tanh, tau = 0.65
    s = S.signed_difficulty(d, cfg)
    assert s.tolist() == pytest.approx(torch.tanh(0.65 * S.centered_rank(d)).tolist())
    raw = build_config("paper-aloha")  # raw, 0.75 * 1.15
    assert raw.tau == pytest.approx(0.8625)
    assert S.signed_difficulty(d, raw).tolist() == pytest.approx(torch.tanh(0.8625 * d).tolist())


def test_alignment_loss_prefers_matching_sign():
    s = torch.tensor([0.8, -0.8])
    good = S.alignment_loss(torch.tensor([0.5, -0.5]), s)
    bad = S.alignment_loss(torch.tensor([-0.5, 0.5]), s)
    assert good < bad


def test_running_stats_rank():
    rs = S.RunningStats(momentum=0.1, reservoir=8)
    rs.update(torch.arange(8, dtype=torch.float32))
    assert rs.percentile(torch.tensor([-1.0, 3.0, 100.0])).tolist() == pytest.approx([0.0, 3.5 / 8, 1.0])
    assert rs.mean == pytest.approx(3.5)


def test_episode_nfe_and_band_costs():
    cfg = build_config("paper-offline-real")  # band [0.28, 0.50 -> 0.45], under 0.35, saving 0.08, debt 0.02
    assert episode_nfe(np.array([10, 10]), np.array([20, 20])) == 0.5
    assert upper_band(cfg, 0.0) == 0.50 and upper_band(cfg, 1.0) == pytest.approx(0.45)
    assert band_cost(0.51, True, cfg, 0.0) == 0.0 - cfg.nfe_saving_weight  # within debt tolerance: still in band
    assert band_cost(0.62, False, cfg, 0.0) == pytest.approx((0.62 - 0.52) / 0.50)
    assert band_cost(0.62, False, cfg, 1.0) == pytest.approx((0.62 - 0.47) / 0.45)  # annealed upper band
    assert band_cost(0.14, True, cfg, 0.0) == pytest.approx(0.35 * (0.28 - 0.14) / 0.28)
    assert band_cost(0.14, False, cfg, 0.0) == 0.0  # under-use only for successful episodes
    assert band_cost(0.40, True, cfg, 0.0) == pytest.approx(-0.08)


def test_budget_rewards_spread_and_success_bonus():
    cfg = build_config("paper-offline-real")
    ks, cs = np.array([15, 15, 15, 15]), np.array([10, 10, 10, 10])  # rho = 1.5, over budget
    r = budget_rewards(ks, cs, success=True, cfg=cfg, progress=0.0)
    p = (1.5 - 0.52) / 0.5
    assert r[:3].tolist() == pytest.approx([-p / 4] * 3)
    assert r[3] == pytest.approx(-p / 4 + 1.0)
    off = build_config("dsrl")
    assert budget_rewards(ks, cs, success=False, cfg=off, progress=0.0).tolist() == [0.0] * 4


def test_presets_and_overrides(tmp_path):
    for name in ("paper-offline-real", "paper-libero-t55", "paper-libero-t10", "paper-libero-t57", "paper-libero-t59",
                 "paper-aloha", "metaworld", "dsrl", "steps-only", "chunks-only", "budget-only", "matched-nfe-dsrl"):
        assert name in PRESETS
        build_config(name)
    t55 = build_config("paper-libero-t55")
    assert (t55.k_min, t55.k_max, t55.c_min, t55.c_max, t55.nfe_lower, t55.nfe_upper_anneal) == (4, 14, 16, 42, 0.34, 0.40)
    assert t55.resolved_target_entropy(34) == -17.0  # "auto" with pi0's 32-wide latent + 2 schedule heads
    dsrl = build_config("dsrl")
    assert not (dsrl.elastic_k or dsrl.elastic_c or dsrl.use_budget or dsrl.use_difficulty_prior)
    m = build_config("matched-nfe-dsrl", overrides=["matched_nfe=0.25"])
    assert m.k0 / m.c0 == pytest.approx(0.25, abs=0.02)
    assert matched_schedule(0.3, 10, range(5, 41)) in [(3, 10), (6, 20), (9, 30), (12, 40)]
    toml = tmp_path / "c.toml"
    toml.write_text("[eqrl]\nk0 = 8\nsignal = 'raw'\n")
    c = build_config("metaworld", toml, ["c0=25", "use_budget=false"])
    assert (c.k0, c.signal, c.c0, c.use_budget) == (8, "raw", 25, False)
    with pytest.raises(EqrlError, match="unknown config key 'k00'"):
        build_config("metaworld", overrides=["k00=3"])
    with pytest.raises(EqrlError, match="expected an integer"):
        build_config("metaworld", overrides=["k0=ten"])
    with pytest.raises(EqrlError, match="k_min <= k0"):
        build_config("metaworld", overrides=["k0=99"])


def test_an_ablation_whose_band_cannot_be_met_is_refused():
    from eqrl_offline.eqrl.config import build_config
    from eqrl_offline.errors import EqrlError

    c = build_config("chunks-only")  # K fixed at 10, C in [5, 40]: K/C in [0.25, 2.0] meets [0.25, 0.35 -> 0.30]
    assert c.reachable_nfe() == (0.25, 2.0)
    with pytest.raises(EqrlError, match=r"cannot be met: K/C reaches only \[0.500, 2.000\]"):
        build_config("chunks-only", overrides=["c_max=20"])  # C <= 20: K/C >= 0.5 > 0.35
    with pytest.raises(EqrlError, match="cannot be met"):
        build_config("steps-only", overrides=["k_max=2", "k0=2", "nfe_lower=0.2", "nfe_upper=0.3", "nfe_upper_anneal=0.3"])
    build_config("dsrl", overrides=["c_max=20"])  # no budget, nothing to meet
