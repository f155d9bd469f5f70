"""The SAC update as it first was (before the performance work), kept only to time and to test the live one against.

``make bench`` times :func:`reference_sac_update` interleaved with ``eqrl.train.sac_update`` on copies of one agent
(``speedup_vs_reference``); ``tests/test_eqrl_agent.py`` checks that both give the same losses, gradients and
parameters. It runs on the live agent's modules and optimizers and differs from the live update in the work only:

- the critic's first layer is one (B, in) @ (in, M·hidden) matmul whose output is transposed to (M, B, hidden), so
  LayerNorm, SiLU and the next layer read a transposed tensor (the live critic keeps (M, B, ·) throughout);
- the actor's encoder runs twice for o and twice for o′ (once for q_std, once for the schedule);
- Q̄ of the actor loss goes through the critic's own weights, so the backward pass computes the critic's weight
  gradients, which the critic optimizer discards (it zeroes them before its own step);
- the actor's three heads run as three matmuls and three squashed Gaussians, each log-density through (x − μ)/σ;
- the critic is written into where LayerNorm outputs could be overwritten (no in-place SiLU without gradients);
- Adam is torch's default (on the CPU, one parameter at a time) rather than fused, and the target critics are updated
  one parameter at a time.

The schedule math (``eqrl/schedule.py``) and every loss are the ones in ``eqrl/agent.py``. :func:`reference_agent`
gives a copy of an agent with the first version's optimizers.
"""

from __future__ import annotations

import copy
import math

import torch

from eqrl_offline.eqrl import schedule as S
from eqrl_offline.eqrl.agent import Decision
from eqrl_offline.eqrl.networks import LOG_STD_MAX, LOG_STD_MIN

F = torch.nn.functional


def reference_agent(agent):
    """A copy of ``agent`` (the same weights, fresh optimizer state) with the first version's optimizers."""
    ref = copy.deepcopy(agent)
    cfg = ref.cfg
    ref.opt_actor = torch.optim.Adam(ref.actor.parameters(), lr=cfg.lr_actor)
    ref.opt_critic = torch.optim.Adam(ref.critic.parameters(), lr=cfg.lr_critic)
    ref.opt_alpha = torch.optim.Adam([ref.log_alpha], lr=cfg.lr_temp)
    return ref


def squashed_gaussian(mean: torch.Tensor, log_std: torch.Tensor, deterministic: bool) -> tuple[torch.Tensor, torch.Tensor]:
    std = log_std.exp()
    x = mean if deterministic else mean + std * torch.randn_like(mean)
    y = torch.tanh(x)
    logp = (-0.5 * ((x - mean) / std) ** 2 - log_std - 0.5 * math.log(2 * math.pi)).sum(-1)
    logp = logp - (2 * (math.log(2.0) - x - F.softplus(-2 * x))).sum(-1)
    return y, logp


def actor_forward(actor, obs_n: torch.Tensor, deterministic: bool, use_k: bool, use_c: bool):
    """The first ``Actor.forward``: the encoder, then each head on its own."""
    h = F.silu(actor.encoder(obs_n))
    out, logps = [], []
    for head, active in ((actor.w_head, True), (actor.k_head, use_k), (actor.c_head, use_c)):
        mean, log_std = head(h).chunk(2, dim=-1)
        y, lp = squashed_gaussian(mean, torch.clamp(log_std, LOG_STD_MIN, LOG_STD_MAX), deterministic)
        out.append(y)
        if active:
            logps.append(lp)
    logp = torch.stack(logps, 0).sum(0) - actor.w_dim * math.log(actor.magnitude)
    return out[0] * actor.magnitude, out[1].squeeze(-1), out[2].squeeze(-1), logp


def decide(agent, obs_n: torch.Tensor, s: torch.Tensor, q: torch.Tensor) -> Decision:
    """``EQRLAgent.decide`` (stochastic) through :func:`actor_forward`."""
    cfg = agent.cfg
    w, z_k, z_c, logp = actor_forward(agent.actor, obs_n, False, cfg.elastic_k, cfg.elastic_c)
    k_hat, c_hat = S.continuous_schedule(s, z_k, z_c, cfg)
    k, c = S.execute(k_hat, c_hat, cfg)
    u = torch.cat([w / cfg.action_magnitude, S.normalize_k(k_hat, cfg)[:, None], S.normalize_c(c_hat, cfg)[:, None]], -1)
    return Decision(w, z_k, z_c, k_hat, c_hat, k, c, u, s, q, logp)


def critic_forward(critic, obs_n: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
    """The first ``CriticEnsemble.forward``: (B, obs), (B, u) -> (M, B)."""
    x = torch.cat([obs_n, u], dim=-1)
    m, d_in, hid = critic.l1.weight.shape
    w1 = critic.l1.weight.permute(1, 0, 2).reshape(d_in, m * hid)
    h = (x @ w1).reshape(x.shape[0], m, hid).transpose(0, 1) + critic.l1.bias
    h = F.silu(critic.norm1(h))
    h = F.silu(critic.norm2(critic.l2(h)))
    return critic.l3(h).squeeze(-1)


def difficulty(agent, obs_n: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """s(o) and q_std(o) = Std_i Q^(i)(o, [w_π(o), K̄0, C̄0]) with batch statistics, the encoder run anew."""
    with torch.no_grad():
        mean, _ = agent.actor.w_head(F.silu(agent.actor.encoder(obs_n))).chunk(2, dim=-1)
        w = torch.tanh(mean) * agent.actor.magnitude / agent.cfg.action_magnitude
        b = obs_n.shape[0]
        u0 = torch.cat([w, agent.k0_bar.expand(b, 1), agent.c0_bar.expand(b, 1)], dim=-1)
        q = critic_forward(agent.critic, obs_n, u0).std(0)
    d = (q - q.mean()) / (q.std() + 1e-8) if q.numel() > 1 else torch.zeros_like(q)
    return S.signed_difficulty(d, agent.cfg), q


def reference_critic_loss(agent, b: dict[str, torch.Tensor]) -> tuple[torch.Tensor, dict]:
    """L_critic = Σ_i mean (Q^(i)(o, ũ) − y)²,  y = R + γ^L (1 − d) · (1/M) Σ_i Q_targ^(i)(o′, ũ′),  ũ′ ~ π(·|o′)."""
    cfg = agent.cfg
    obs_n, next_n = agent.norm_obs(b["obs"]), agent.norm_obs(b["next_obs"])
    with torch.no_grad():
        s_next, q_next = difficulty(agent, next_n)
        nxt = decide(agent, next_n, s_next, q_next)
        q_targ = critic_forward(agent.critic_targ, next_n, nxt.u).mean(0)
        if cfg.backup_entropy:
            q_targ = q_targ - agent.alpha * nxt.logp
        y = b["reward"] + cfg.discount ** b["length"] * (1.0 - b["done"]) * q_targ
    q = critic_forward(agent.critic, obs_n, b["u"])
    loss = ((q - y[None]) ** 2).mean(1).sum()
    return loss, {"critic_loss": float(loss.detach()), "q_mean": float(q.mean().detach()), "y_mean": float(y.mean())}


def reference_actor_loss(agent, b: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor, dict]:
    """L_actor = E[α log π(u|o) − Q̄(o, ũ)] + λ_align · L_align(a_alloc, s); returns log π for the α loss."""
    cfg = agent.cfg
    obs_n = agent.norm_obs(b["obs"])
    s, q_std = difficulty(agent, obs_n)
    d = decide(agent, obs_n, s, q_std)
    q_bar = critic_forward(agent.critic, obs_n, d.u).mean(0)
    sac = (agent.alpha.detach() * d.logp - q_bar).mean()
    loss, align = sac, torch.zeros(())
    if cfg.difficulty_weight > 0 and (cfg.elastic_k or cfg.elastic_c):
        align = S.alignment_loss(S.allocation(S.normalize_k(d.k_hat, cfg), S.normalize_c(d.c_hat, cfg)), s)
        loss = loss + cfg.difficulty_weight * align
    info = {"actor_loss": float(sac.detach()), "align_loss": float(align.detach()), "q_std": float(q_std.mean()),
            "entropy": float(-d.logp.mean().detach()), "mean_K_hat": float(d.k_hat.mean().detach()),
            "mean_C_hat": float(d.c_hat.mean().detach())}
    return loss, d.logp.detach(), info


def reference_sac_update(agent, b: dict[str, torch.Tensor]) -> dict:
    """One SAC update of ``agent`` (critics, actor, temperature, targets), the first version's way; returns the same
    info as ``eqrl.train.sac_update``."""
    critic_loss, info = reference_critic_loss(agent, b)
    agent.opt_critic.zero_grad(set_to_none=True)
    critic_loss.backward()
    agent.opt_critic.step()
    actor_loss, logp, actor_info = reference_actor_loss(agent, b)
    agent.opt_actor.zero_grad(set_to_none=True)
    actor_loss.backward()
    agent.opt_actor.step()
    alpha_loss = agent.temperature_loss(logp)
    agent.opt_alpha.zero_grad(set_to_none=True)
    alpha_loss.backward()
    agent.opt_alpha.step()
    # target: θ_targ ← (1 − τ) θ_targ + τ θ, one parameter at a time
    tau = agent.cfg.tau_polyak
    with torch.no_grad():
        for p, pt in zip(agent.critic.parameters(), agent.critic_targ.parameters(), strict=True):
            pt.mul_(1 - tau).add_(p, alpha=tau)
    return {**info, **actor_info, "alpha": float(agent.alpha.detach())}
