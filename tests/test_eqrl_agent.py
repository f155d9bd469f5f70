"""Agent-level checks: Bellman target, vectorized ensemble, actor bounds, learning on a known problem, resume."""

from __future__ import annotations

import numpy as np
import polars as pl
import pytest
import torch

from eqrl_offline.data import Store, ingest
from eqrl_offline.eqrl.agent import EQRLAgent, as_floats
from eqrl_offline.eqrl.config import build_config
from eqrl_offline.eqrl.networks import CriticEnsemble, LoopCriticEnsemble
from eqrl_offline.eqrl.policy_io import load_agent
from eqrl_offline.eqrl.resume import resume_run
from eqrl_offline.eqrl.train import new_run, silent_success, train
from eqrl_offline.errors import EqrlError
from synthetic import EasyHardSampler, write_easy_hard_dataset


@pytest.fixture(scope="module")
def easy_hard_store(tmp_path_factory):
    root = tmp_path_factory.mktemp("eh")
    write_easy_hard_dataset(root / "ds")
    ingest(root / "ds", root / "store")
    return Store(root / "store")


def small_cfg(preset="metaworld", **kw):
    base = dict(k_min=1, k0=4, k_max=8, c_min=2, c0=10, c_max=20, num_qs=4, hidden=64, batch=128, train_steps=1200,
                warmup_queries=64, log_every=20, checkpoint_every=400, episodes_per_collection=8,
                grad_steps_per_collection=10, nfe_lower=0.1, nfe_upper=0.6, nfe_upper_anneal=0.6, lr_actor=3e-4,
                proxy_reward_scale=5.0, proxy_success_threshold=0.05, discount=0.99, lambda_cost=5.0,
                proxy_drift_weight=0.0)
    base.update(kw)
    return build_config(preset, overrides=[f"{k}={v}" for k, v in base.items()])


def test_bellman_target_uses_gamma_to_the_L_and_ensemble_mean():
    cfg = small_cfg()
    agent = EQRLAgent(cfg, 2, 2, np.zeros(2), np.ones(2))
    torch.manual_seed(0)
    b = {"obs": torch.randn(5, 2), "u": torch.rand(5, 4) * 2 - 1, "reward": torch.randn(5),
         "next_obs": torch.randn(5, 2), "length": torch.tensor([1.0, 5, 10, 20, 3]), "done": torch.tensor([0.0, 0, 1, 0, 0])}
    rng_state = torch.get_rng_state()
    loss, _ = agent.critic_loss(b)
    torch.set_rng_state(rng_state)
    with torch.no_grad():
        nxt_n = agent.norm_obs(b["next_obs"])
        s, q = agent.difficulty_batch(nxt_n)
        d = agent.decide(nxt_n, s, q)
        y = b["reward"] + cfg.discount ** b["length"] * (1 - b["done"]) * agent.critic_targ(nxt_n, d.u).mean(0)
        expected = ((agent.critic(agent.norm_obs(b["obs"]), b["u"]) - y[None]) ** 2).mean(1).sum()
    assert float(loss) == pytest.approx(float(expected), rel=1e-5)


def test_vectorized_ensemble_equals_a_loop_of_critics():
    torch.manual_seed(0)
    vec = CriticEnsemble(3, 4, 16, 5)
    loop = LoopCriticEnsemble(3, 4, 16, 5)
    with torch.no_grad():
        for i, net in enumerate(loop.nets):
            net[0].weight.copy_(vec.l1.weight[i].T)
            net[0].bias.copy_(vec.l1.bias[i, 0])
            net[3].weight.copy_(vec.l2.weight[i].T)
            net[3].bias.copy_(vec.l2.bias[i, 0])
            net[6].weight.copy_(vec.l3.weight[i].T)
            net[6].bias.copy_(vec.l3.bias[i, 0])
    o, u = torch.randn(7, 3), torch.randn(7, 4)
    torch.testing.assert_close(vec(o, u), loop(o, u), rtol=1e-5, atol=1e-5)
    assert vec(o, u).shape == (5, 7)


def test_actor_heads_are_bounded_and_schedule_in_range():
    cfg = small_cfg()
    agent = EQRLAgent(cfg, 2, 3, np.zeros(2), np.ones(2))
    d = agent.act(np.random.default_rng(0).normal(size=(64, 2)) * 10)
    assert d.w.abs().max() <= cfg.action_magnitude
    assert d.z_k.abs().max() <= 1 and d.z_c.abs().max() <= 1
    assert d.K.min() >= cfg.k_min and d.K.max() <= cfg.k_max and d.C.min() >= cfg.c_min and d.C.max() <= cfg.c_max
    assert d.u.shape == (64, 5) and d.u[:, 3:].abs().max() <= 1


def _train(store, cfg, out):
    torch.set_num_threads(1)
    run = new_run(cfg, store, EasyHardSampler())
    train(run, out)
    return run


def _schedule_by_difficulty(agent, store):
    st = store.states()
    d = agent.act(st, deterministic=True, update_stats=False)
    hard = st[:, 0] > 0.5
    return (d.K[hard].float().mean().item(), d.C[hard].float().mean().item(),
            d.K[~hard].float().mean().item(), d.C[~hard].float().mean().item())


def test_eqrl_learns_more_steps_and_shorter_chunks_in_hard_states(easy_hard_store, tmp_path):
    tr = _train(easy_hard_store, small_cfg(), tmp_path / "eqrl")
    kh, ch, ke, ce = _schedule_by_difficulty(tr.agent, easy_hard_store)
    assert kh > ke + 1.0, (kh, ke)
    assert ch < ce - 2.0, (ch, ce)
    nfe = pl.read_parquet(tmp_path / "eqrl" / "metrics.parquet")["episode_nfe"].tail(5).mean()
    assert tr.cfg.nfe_lower - 0.05 <= nfe <= tr.cfg.nfe_upper + tr.cfg.budget_debt_tolerance, nfe


def test_dsrl_never_moves_k_or_c(easy_hard_store, tmp_path):
    tr = _train(easy_hard_store, small_cfg("dsrl", train_steps=200), tmp_path / "dsrl")
    d = tr.agent.act(easy_hard_store.states(), deterministic=False, update_stats=False)
    assert set(d.K.tolist()) == {4} and set(d.C.tolist()) == {10}
    m = pl.read_parquet(tmp_path / "dsrl" / "metrics.parquet")
    assert set(m["mean_K"].drop_nans().to_list()) == {4.0} and set(m["mean_C"].drop_nans().to_list()) == {10.0}


def test_a_run_whose_proxy_never_calls_a_success_says_so(easy_hard_store, tmp_path):
    """With θ_succ below every episode's mean executed error no success bonus or success-only band term can act."""
    never = _train(easy_hard_store, small_cfg("dsrl", train_steps=200, proxy_success_threshold=1e-9), tmp_path / "never")
    assert all(m["proxy_success"] == 0 for m in never.metrics)
    note = silent_success(never.metrics, never.cfg)
    low = min(m["proxy_err"] for m in never.metrics)
    assert note is not None and f"{low:.3g}" in note and "θ_succ = 1e-09" in note
    always = _train(easy_hard_store, small_cfg("dsrl", train_steps=200, proxy_success_threshold=1e9), tmp_path / "always")
    assert silent_success(always.metrics, always.cfg) is None and always.metrics[-1]["proxy_success"] == 1.0
    assert silent_success([], never.cfg) is None


def test_budget_only_schedule_ignores_difficulty(easy_hard_store, tmp_path):
    """The trained budget-only adaptor gives the same (K, C) whatever the difficulty signal s(o) says."""
    tr = _train(easy_hard_store, small_cfg("budget-only", train_steps=400), tmp_path / "bo")
    obs_n = tr.agent.norm_obs(torch.as_tensor(easy_hard_store.states()))
    n = obs_n.shape[0]
    with torch.no_grad():
        torch.manual_seed(1)
        lo = tr.agent.decide(obs_n, torch.full((n,), -1.0), torch.zeros(n), deterministic=True)
        hi = tr.agent.decide(obs_n, torch.full((n,), 1.0), torch.zeros(n), deterministic=True)
    assert torch.equal(lo.K, hi.K) and torch.equal(lo.C, hi.C)
    eqrl = small_cfg()
    agent = EQRLAgent(eqrl, 2, 2, np.zeros(2), np.ones(2))
    with torch.no_grad():
        lo = agent.decide(obs_n, torch.full((n,), -1.0), torch.zeros(n), deterministic=True)
        hi = agent.decide(obs_n, torch.full((n,), 1.0), torch.zeros(n), deterministic=True)
    assert (hi.K > lo.K).all() and (hi.C < lo.C).all()  # the full method does respond to s(o)


def test_resume_reproduces_an_uninterrupted_run(easy_hard_store, tmp_path):
    cfg = small_cfg(train_steps=300, checkpoint_every=100)
    full = new_run(cfg, easy_hard_store, EasyHardSampler())
    train(full, tmp_path / "full")
    part = new_run(cfg, easy_hard_store, EasyHardSampler())
    train(part, tmp_path / "part", stop_at=140)
    again = new_run(cfg, easy_hard_store, EasyHardSampler())
    resume_run(again, tmp_path / "part")
    assert again.step == 140
    train(again, tmp_path / "part")
    a = pl.read_parquet(tmp_path / "full" / "metrics.parquet")
    b = pl.read_parquet(tmp_path / "part" / "metrics.parquet")
    assert a.equals(b)
    for k, v in full.agent.actor.state_dict().items():
        torch.testing.assert_close(v, again.agent.actor.state_dict()[k], rtol=0, atol=0)


def test_same_seed_same_numbers_and_checkpoint_roundtrip(easy_hard_store, tmp_path):
    cfg = small_cfg(train_steps=120)
    a = _train(easy_hard_store, cfg, tmp_path / "a")
    b = _train(easy_hard_store, cfg, tmp_path / "b")
    assert pl.read_parquet(tmp_path / "a" / "metrics.parquet").equals(pl.read_parquet(tmp_path / "b" / "metrics.parquet"))
    agent, meta = load_agent(tmp_path / "a", EasyHardSampler())
    obs = easy_hard_store.states()[:16]
    torch.testing.assert_close(agent.actor.mode_w(agent.norm_obs(torch.as_tensor(obs))),
                               a.agent.actor.mode_w(a.agent.norm_obs(torch.as_tensor(obs))))
    assert meta["sampler_id"] == "easy-hard" and b.step == 120


@pytest.mark.parametrize("w_dim", [4, 20])
def test_update_gives_the_reference_losses_gradients_and_parameters(w_dim):
    """The live update (critic in the (M, B, ·) layout, one encoder pass, no critic weight gradients in the actor loss,
    merged actor heads, fused Adam, a multi-tensor target update) against the first version kept in
    experiments/reference_update.py: the same critic values, the same losses and actor gradients, and the same
    parameters after three updates from one state."""
    from eqrl_offline.eqrl.train import sac_update
    from eqrl_offline.experiments.reference_update import (
        critic_forward,
        reference_actor_loss,
        reference_agent,
        reference_sac_update,
    )

    cfg = small_cfg(num_qs=4, hidden=32)
    torch.manual_seed(0)
    a = EQRLAgent(cfg, 2, w_dim, np.zeros(2), np.ones(2))
    ref = reference_agent(a)
    assert not ref.opt_critic.defaults["fused"] and a.opt_critic.defaults["fused"]
    g = torch.Generator().manual_seed(3)
    b = {"obs": torch.randn(64, 2, generator=g), "u": torch.rand(64, w_dim + 2, generator=g) * 2 - 1,
         "reward": torch.randn(64, generator=g), "next_obs": torch.randn(64, 2, generator=g),
         "length": torch.randint(1, 20, (64,), generator=g).float(), "done": (torch.rand(64, generator=g) < 0.1).float()}
    with torch.no_grad():  # the in-place path
        torch.testing.assert_close(a.critic(b["obs"], b["u"]), critic_forward(a.critic, b["obs"], b["u"]))
    q = a.critic(b["obs"], b["u"])
    assert q.shape == (4, 64)
    torch.testing.assert_close(q, critic_forward(a.critic, b["obs"], b["u"]))
    torch.manual_seed(5)
    la, _, _ = a.actor_loss(b)
    la.backward()
    torch.manual_seed(5)
    lr, _, _ = reference_actor_loss(ref, b)
    lr.backward()
    torch.testing.assert_close(la, lr)
    for (n, p), (_, r) in zip(a.actor.named_parameters(), ref.actor.named_parameters(), strict=True):
        torch.testing.assert_close(p.grad, r.grad, msg=n)
    assert all(p.grad is None for p in a.critic.parameters())  # the work the live update skips
    assert all(p.grad is not None for p in ref.critic.parameters())
    for step in range(3):
        torch.manual_seed(10 + step)
        ia = sac_update(a, b)
        torch.manual_seed(10 + step)
        ir = reference_sac_update(ref, b)
        assert ia.keys() == ir.keys()
        for k in ia:
            assert ia[k] == pytest.approx(ir[k], rel=1e-5, abs=1e-6), (step, k)
    for m in ("actor", "critic", "critic_targ"):
        for (n, p), (_, r) in zip(getattr(a, m).named_parameters(), getattr(ref, m).named_parameters(), strict=True):
            torch.testing.assert_close(p, r, msg=f"{m}.{n}")


def test_the_train_bench_speedup_is_the_median_of_interleaved_round_ratios():
    from eqrl_offline.experiments.train_bench import fixed_batch, make_agent, rates

    _, agent = make_agent(4)
    r = rates(agent, fixed_batch(4, n=32), steps=1, rounds=3)
    assert r["rounds"] == 3 and r["current"] > 0 and r["reference"] > 0
    lo, hi = r["speedup_range"]
    assert lo <= r["speedup"] <= hi


def test_compile_rule_auto_on_off(monkeypatch):
    from eqrl_offline.eqrl.compiled import COMPILE_MIN_STEPS, wants_compile

    monkeypatch.delenv("MKL_CBWR", raising=False)
    assert wants_compile("auto", COMPILE_MIN_STEPS, "cpu") and not wants_compile("auto", COMPILE_MIN_STEPS - 1, "cpu")
    assert not wants_compile("auto", 10**6, "cuda")  # auto is measured on the CPU only; "on" compiles anywhere
    assert wants_compile("on", 1, "cuda") and not wants_compile("off", 10**6, "cpu")
    monkeypatch.setenv("MKL_CBWR", "COMPATIBLE")  # --numerics reproducible: the pinned oneMKL branch stays in charge
    assert not wants_compile("auto", 10**6, "cpu") and wants_compile("on", 1, "cpu")
    with pytest.raises(EqrlError, match="compile_update 'yes'; expected auto, on or off"):
        small_cfg(compile_update="yes")


def test_a_failed_compile_stays_eager_with_one_warning_unless_strict(monkeypatch):
    from eqrl_offline.eqrl import compiled as C

    def broken_compile(fn, **kw):
        def boom(*a, **k):
            raise RuntimeError("no C++ compiler")
        return boom

    monkeypatch.setattr(torch, "compile", broken_compile)
    f = C.compiled(lambda x: x * 2, strict=False)
    with pytest.warns(RuntimeWarning, match="stays eager"):
        assert f(torch.tensor(3.0)) == 6.0
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # once: the second call warns no more
        assert f(torch.tensor(4.0)) == 8.0 and f.state["fell_back"]
    # an agent whose compile fails runs the eager update, bit for bit, and says it did not compile
    import copy

    from eqrl_offline.eqrl.train import sac_update

    torch.manual_seed(0)
    eager = EQRLAgent(small_cfg(num_qs=4, hidden=32), 3, 12, np.zeros(3), np.ones(3))
    failed = copy.deepcopy(eager)
    failed.compile_losses(strict=False)
    g = torch.Generator().manual_seed(3)
    b = {"obs": torch.randn(32, 3, generator=g), "u": torch.rand(32, 14, generator=g) * 2 - 1,
         "reward": torch.randn(32, generator=g), "next_obs": torch.randn(32, 3, generator=g),
         "length": torch.full((32,), 5.0), "done": torch.zeros(32)}
    for a in (eager, failed):
        torch.manual_seed(1)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            sac_update(a, b)
            sac_update(a, b)
    assert failed.compile_requested and not failed.compiled_update
    for (n, p), (_, q) in zip(failed.actor.named_parameters(), eager.actor.named_parameters(), strict=True):
        assert torch.equal(p, q), n
    with pytest.raises(RuntimeError, match="no C\\+\\+ compiler"):
        C.compiled(lambda x: x, strict=True)(torch.tensor(1.0))


@pytest.mark.slow
@pytest.mark.parametrize("preset", ["metaworld", "dsrl", "steps-only", "chunks-only"])  # both heads, none, one each
def test_the_compiled_update_gives_the_eager_numbers(preset):
    """compile_update: the same losses, metrics and parameters after three updates from one state as the eager
    update (float tolerance), and the same again from the same seed (the compiled run repeats); acting between
    updates keeps the eager forms, bit for bit."""
    import copy

    from eqrl_offline.eqrl.train import sac_update

    cfg = small_cfg(preset, num_qs=4, hidden=32)
    torch.manual_seed(0)
    eager = EQRLAgent(cfg, 3, 12, np.zeros(3), np.ones(3))
    fast, again = copy.deepcopy(eager), copy.deepcopy(eager)
    fast.compile_losses(strict=True)
    again.compile_losses(strict=True)
    g = torch.Generator().manual_seed(3)
    b = {"obs": torch.randn(64, 3, generator=g), "u": torch.rand(64, 14, generator=g) * 2 - 1,
         "reward": torch.randn(64, generator=g), "next_obs": torch.randn(64, 3, generator=g),
         "length": torch.randint(1, 20, (64,), generator=g).float(), "done": (torch.rand(64, generator=g) < 0.1).float()}
    for step in range(3):
        infos = []
        for a in (eager, fast, again):
            torch.manual_seed(10 + step)
            infos.append(as_floats(sac_update(a, b)))
        for k in infos[0]:
            assert infos[1][k] == pytest.approx(infos[0][k], rel=1e-4, abs=1e-5), (step, k)
            assert infos[2][k] == infos[1][k], (step, k)
    assert fast.compiled_update and not eager.compiled_update
    obs = b["obs"].numpy()
    torch.manual_seed(3)
    d_fast = fast.act(obs, update_stats=False)
    torch.manual_seed(3)
    d_again = again.act(obs, update_stats=False)
    assert torch.equal(d_fast.logp, d_again.logp) and not fast.actor.for_compile and not fast.critic.for_compile
    with pytest.raises(TypeError, match="copy it before compile_losses"):
        copy.deepcopy(fast)
    for m in ("actor", "critic", "critic_targ"):
        for (n, p), (_, q), (_, r) in zip(getattr(fast, m).named_parameters(), getattr(eager, m).named_parameters(),
                                          getattr(again, m).named_parameters(), strict=True):
            torch.testing.assert_close(p, q, rtol=1e-4, atol=1e-5, msg=f"{m}.{n}")
            assert torch.equal(p, r), f"{m}.{n}"


@pytest.mark.slow
def test_a_run_with_compile_update_on_trains_compiled_and_records_it(easy_hard_store, tmp_path, monkeypatch):
    import json

    from eqrl_offline.eqrl import compiled

    monkeypatch.delenv("MKL_CBWR", raising=False)  # fast numerics, where auto decides by the run's length
    monkeypatch.setattr(compiled, "COMPILE_MIN_STEPS", 60)
    _train(easy_hard_store, small_cfg(train_steps=60, compile_update="on"), tmp_path / "on")
    _train(easy_hard_store, small_cfg(train_steps=60), tmp_path / "auto-long")  # auto at the threshold: compiled
    _train(easy_hard_store, small_cfg(train_steps=59), tmp_path / "auto-short")  # below it: eager
    on, long, short = (json.loads((tmp_path / d / "config.json").read_text()) for d in ("on", "auto-long", "auto-short"))
    assert on["compiled_update"] is True and on["eqrl"]["compile_update"] == "on"
    assert long["compiled_update"] is True and short["compiled_update"] is False
    m = pl.read_parquet(tmp_path / "on" / "metrics.parquet")
    assert m.height == 3 and m["critic_loss"].is_finite().all()


def test_resume_needs_the_update_the_run_ran(easy_hard_store, tmp_path):
    """A run saved before compile_update existed (no key, no compiled_update) resumes eager; asking it to resume
    compiled, or an eager run to resume compiled, is refused by name before any work."""
    import json

    cfg = small_cfg(train_steps=120, checkpoint_every=40)
    part = new_run(cfg, easy_hard_store, EasyHardSampler())
    train(part, tmp_path / "part", stop_at=40)
    doc = json.loads((tmp_path / "part" / "config.json").read_text())
    assert doc["compiled_update"] is False
    del doc["eqrl"]["compile_update"], doc["compiled_update"]  # as saved before the key existed
    (tmp_path / "part" / "config.json").write_text(json.dumps(doc))
    again = new_run(cfg, easy_hard_store, EasyHardSampler())
    resume_run(again, tmp_path / "part")
    assert again.step == 40
    on = new_run(small_cfg(train_steps=120, checkpoint_every=40, compile_update="on"), easy_hard_store, EasyHardSampler())
    with pytest.raises(EqrlError, match="trained with the eager update, this run would compile it; resume with --set "
                                        "compile_update=off"):
        resume_run(on, tmp_path / "part")
