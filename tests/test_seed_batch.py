"""Several seeds in one process: the batched update is the single-seed SAC update with a seed axis (checked with the
actor's sampling noise set to zero, where both must give the same parameters), and its bench runs."""

from __future__ import annotations

import copy

import pytest
import torch

from eqrl_offline.eqrl.train import sac_update
from eqrl_offline.experiments.seed_batch import SeedBatch, _agents, _batch


def test_a_batched_update_is_each_seeds_own_update(monkeypatch):
    """The critic's and the actor's gradients, per seed, are those of the seed's own losses; after a whole update
    the critic, the targets and α are those of the seed updated alone (the actor to within one Adam step of its
    near-zero gradients, which the first normalized step turns into ±lr)."""
    real_randn = torch.randn
    monkeypatch.setattr(torch, "randn", lambda *a, **k: torch.zeros(*a, **{x: v for x, v in k.items() if x != "generator"})
                        if not k.get("generator") else real_randn(*a, **k))
    agents = _agents([0, 1], w_dim=12)
    alone = [copy.deepcopy(a) for a in agents]
    for a in alone:
        a.critic_targ.requires_grad_(False)
    batches = [_batch(32, 12, i) for i in range(2)]
    stacked = {k: torch.stack([b[k] for b in batches]) for k in batches[0]}
    sb = SeedBatch(agents)
    p = {k: v.detach() for k, v in sb.params.items()}
    g_critic = sb._critic_grad(p, sb.buffers, stacked)
    g_actor, logp = sb._actor_grad(p, sb.buffers, stacked)
    for s, (a, b) in enumerate(zip(alone, batches, strict=True)):
        a.opt_critic.zero_grad()
        a.critic_loss(b)[0].backward()
        for k, v in a.critic.named_parameters():
            assert torch.allclose(g_critic[f"critic.{k}"][s], v.grad, atol=1e-6), ("critic", s, k)
        a.opt_actor.zero_grad()
        loss, lp, _ = a.actor_loss(b)
        loss.backward()
        for k, v in a.actor.named_parameters():
            assert torch.allclose(g_actor[f"actor.{k}"][s], v.grad, atol=1e-6), ("actor", s, k)
        assert torch.allclose(logp[s], lp)
    sb.update(stacked)
    lr = agents[0].cfg.lr_actor
    for s, (a, b) in enumerate(zip(alone, batches, strict=True)):
        sac_update(a, b)
        for name, mod, tol in (("critic", a.critic, 1e-4), ("critic_targ", a.critic_targ, 1e-6), ("actor", a.actor, 2 * lr)):
            for k, v in mod.state_dict().items():
                got = sb.params[f"{name}.{k}"][s].detach()
                assert torch.allclose(got, v, atol=tol), (s, name, k, float((got - v).abs().max()))
        assert float(sb.params["log_alpha"][s]) == pytest.approx(float(a.log_alpha.detach()), abs=1e-6)
    assert not torch.equal(sb.params["actor.w_head.weight"][0], sb.params["actor.w_head.weight"][1])  # apart


def test_the_bench_measures_both_ways():
    from eqrl_offline.experiments.seed_batch import bench

    doc = bench([2], seconds=0.5, threads=1)
    r = doc["seeds"]["2"]
    assert r["batched_seed_updates_per_s"] > 0 and r["processes_seed_updates_per_s"] > 0
    assert r["ratio"] == pytest.approx(r["batched_seed_updates_per_s"] / r["processes_seed_updates_per_s"])
