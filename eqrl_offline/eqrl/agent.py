"""The EQRL SAC agent (paper §3.3–3.4): critic ensemble over (o, [w, K̄, C̄]), latent-schedule actor,
temperature, difficulty-guided schedule and the alignment loss. Every loss is visible below.

    q_std(o)  = Std_i Q^(i)(o, [w_π(o), K̄0, C̄0])                                  (difficulty source)
    s(o)      = tanh(τ r_c(d(o)))                                               (signed difficulty)
    y         = R + γ^L (1 − d) · (1/M) Σ_i Q_targ^(i)(o′, ũ′),  ũ′ ~ π(·|o′)         (Bellman target, §3.4)
                (``backup_entropy=False``, jaxrl's name: the paper's target has no −α log π(ũ′|o′) term)
    L_critic  = Σ_i mean (Q^(i)(o, ũ) − y)²
    L_actor   = E[α log π(u|o) − Q̄(o, ũ)] + λ_align · L_align(a_alloc, s)
    L_α       = −E[log α · (log π(u|o) + H_target)]
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import numpy as np
import torch

from eqrl_offline.eqrl import schedule as S
from eqrl_offline.eqrl.config import EQRLConfig
from eqrl_offline.eqrl.networks import Actor, CriticEnsemble


@dataclass
class Decision:
    """A batch of query actions: latent w, z heads, continuous and integer schedule, critic input ũ."""

    w: torch.Tensor
    z_k: torch.Tensor
    z_c: torch.Tensor
    k_hat: torch.Tensor
    c_hat: torch.Tensor
    K: torch.Tensor
    C: torch.Tensor
    u: torch.Tensor
    s: torch.Tensor
    q_std: torch.Tensor
    logp: torch.Tensor

    def cpu(self) -> Decision:
        """The same decision with every tensor on the CPU (what a rollout hands to numpy)."""
        return Decision(*(getattr(self, f).cpu() for f in self.__dataclass_fields__))


def as_floats(info: dict) -> dict:
    """An update's metrics (0-d tensors, left on their device so that an update never waits for it) as floats."""
    return {k: float(v) for k, v in info.items()}


class EQRLAgent:
    """Every parameter, buffer and intermediate on ``device``; :meth:`act` takes numpy observations and returns its
    decision on the CPU (the running q_std statistics live there too)."""

    def __init__(self, cfg: EQRLConfig, obs_dim: int, w_dim: int, obs_mean: np.ndarray, obs_std: np.ndarray,
                 device: str | torch.device = "cpu"):
        self.cfg = cfg
        self.device = dev = torch.device(device)
        self.obs_dim, self.w_dim = obs_dim, w_dim
        self.u_dim = w_dim + 2
        self.obs_mean = torch.as_tensor(obs_mean, dtype=torch.float32).to(dev)
        self.obs_std = torch.as_tensor(obs_std, dtype=torch.float32).clamp_min(1e-2).to(dev)
        # built on the CPU and moved, so that a seed gives the same initial weights on every device
        self.actor = Actor(obs_dim, w_dim, cfg.hidden, cfg.action_magnitude).to(dev)
        self.critic = CriticEnsemble(obs_dim, self.u_dim, cfg.hidden, cfg.num_qs).to(dev)
        self.critic_targ = copy.deepcopy(self.critic).requires_grad_(False)
        self.log_alpha = torch.tensor(float(np.log(cfg.init_temperature)), device=dev, requires_grad=True)
        # fused: one Adam kernel per optimizer over all its parameters (the same algorithm as the per-parameter loop)
        self.opt_actor = torch.optim.Adam(self.actor.parameters(), lr=cfg.lr_actor, fused=True)
        self.opt_critic = torch.optim.Adam(self.critic.parameters(), lr=cfg.lr_critic, fused=True)
        self.opt_alpha = torch.optim.Adam([self.log_alpha], lr=cfg.lr_temp, fused=True)
        active = w_dim + int(cfg.elastic_k) + int(cfg.elastic_c)
        self.target_entropy = cfg.resolved_target_entropy(active)
        self.running = S.RunningStats(cfg.running_momentum)
        self.k0_bar = S.normalize_k(torch.tensor(float(cfg.k0), device=dev), cfg)
        self.c0_bar = S.normalize_c(torch.tensor(float(cfg.c0), device=dev), cfg)

    # ---- difficulty ---------------------------------------------------------------------------------
    def norm_obs(self, obs: torch.Tensor) -> torch.Tensor:
        return (obs - self.obs_mean) / self.obs_std

    def q_std(self, obs_n: torch.Tensor, h: torch.Tensor | None = None) -> torch.Tensor:
        """q_std(o) = Std_i Q^(i)(o, [w_π(o), K̄0, C̄0]), the ensemble's disagreement at the base schedule
        (``h``: the actor's encoder features of ``obs_n`` when already computed)."""
        with torch.no_grad():
            w = self.actor.mode_w(obs_n, None if h is None else h.detach()) / self.cfg.action_magnitude
            b = obs_n.shape[0]
            u0 = torch.cat([w, self.k0_bar.expand(b, 1), self.c0_bar.expand(b, 1)], dim=-1)
            return self.critic(obs_n, u0).std(0)

    def difficulty_batch(self, obs_n: torch.Tensor, h: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """s(o) with batch statistics (during updates): d standardized within the batch, r_c its centered rank."""
        q = self.q_std(obs_n, h)
        d = (q - q.mean()) / (q.std() + 1e-8) if q.numel() > 1 else torch.zeros_like(q)
        return S.signed_difficulty(d, self.cfg), q

    def difficulty_running(self, obs_n: torch.Tensor, update: bool = True) -> tuple[torch.Tensor, torch.Tensor]:
        """s(o) with running statistics (during rollout), so a single query has a defined rank."""
        q = self.q_std(obs_n).cpu()
        d = self.running.normalize(q)
        rank = self.running.percentile(q)
        s = S.signed_difficulty(d, self.cfg, rank=rank)
        if update:
            self.running.update(q)
        return s.to(obs_n.device), q.to(obs_n.device)

    # ---- acting -------------------------------------------------------------------------------------
    def decide(self, obs_n: torch.Tensor, s: torch.Tensor, q: torch.Tensor, deterministic: bool = False,
               deterministic_z: bool | None = None, h: torch.Tensor | None = None) -> Decision:
        cfg = self.cfg
        w, z_k, z_c, logp = self.actor(obs_n, deterministic, cfg.elastic_k, cfg.elastic_c, deterministic_z, h=h)
        k_hat, c_hat = S.continuous_schedule(s, z_k, z_c, cfg)
        k, c = S.execute(k_hat, c_hat, cfg)
        u = torch.cat([w / cfg.action_magnitude, S.normalize_k(k_hat, cfg)[:, None], S.normalize_c(c_hat, cfg)[:, None]], -1)
        return Decision(w, z_k, z_c, k_hat, c_hat, k, c, u, s, q, logp)

    def act(self, obs: np.ndarray, deterministic: bool = False, update_stats: bool = True,
            deterministic_z: bool | None = None) -> Decision:
        with torch.no_grad():
            obs_n = self.norm_obs(torch.as_tensor(obs, dtype=torch.float32).to(self.device))
            s, q = self.difficulty_running(obs_n, update=update_stats)
            return self.decide(obs_n, s, q, deterministic, deterministic_z).cpu()

    @property
    def alpha(self) -> torch.Tensor:
        return self.log_alpha.exp()

    # ---- learning -----------------------------------------------------------------------------------
    def critic_loss(self, b: dict[str, torch.Tensor]) -> tuple[torch.Tensor, dict]:
        """Mean-squared Bellman error of every member against the paper's macro-step target

            y = R + γ^L (1 − d) · (1/M) Σ_i Q_targ^(i)(o′, ũ′),   ũ′ ~ π(·|o′)

        ``cfg.backup_entropy`` (default False, as in the paper) adds SAC's soft backup −α log π(ũ′|o′) to the target.
        The actor's encoder runs once for o′: q_std and ũ′ read the same features."""
        obs_n, next_n = self.norm_obs(b["obs"]), self.norm_obs(b["next_obs"])
        with torch.no_grad():
            h_next = self.actor.encode(next_n)
            s_next, q_next = self.difficulty_batch(next_n, h_next)
            nxt = self.decide(next_n, s_next, q_next, h=h_next)
            q_targ = self.critic_targ(next_n, nxt.u).mean(0)
            if self.cfg.backup_entropy:
                q_targ = q_targ - self.alpha * nxt.logp
            y = b["reward"] + self.cfg.discount ** b["length"] * (1.0 - b["done"]) * q_targ
        q = self.critic(obs_n, b["u"])
        loss = ((q - y[None]) ** 2).mean(1).sum()
        return loss, {"critic_loss": loss.detach(), "q_mean": q.mean().detach(), "y_mean": y.mean()}

    def actor_loss(self, b: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor, dict]:
        """L_sac = E[α log π − Q̄(o, ũ)] plus λ_align · L_align(a_alloc, s); returns log π for the α loss.

        The actor's encoder runs once for o (q_std reads its features detached), and Q̄ is taken through the critic's
        detached weights, so the backward pass computes no critic weight gradients (the critic optimizer would discard
        them: it zeroes them before its own step)."""
        obs_n = self.norm_obs(b["obs"])
        h = self.actor.encode(obs_n)
        s, q_std = self.difficulty_batch(obs_n, h)
        d = self.decide(obs_n, s, q_std, h=h)
        frozen = {k: v.detach() for k, v in self.critic.named_parameters()}
        q_bar = torch.func.functional_call(self.critic, frozen, (obs_n, d.u)).mean(0)
        sac = (self.alpha.detach() * d.logp - q_bar).mean()
        loss = sac
        align = torch.zeros((), device=obs_n.device)
        if self.cfg.difficulty_weight > 0 and (self.cfg.elastic_k or self.cfg.elastic_c):
            a_alloc = S.allocation(S.normalize_k(d.k_hat, self.cfg), S.normalize_c(d.c_hat, self.cfg))
            align = S.alignment_loss(a_alloc, s)
            loss = loss + self.cfg.difficulty_weight * align
        info = {"actor_loss": sac.detach(), "align_loss": align.detach(), "q_std": q_std.mean(),
                "entropy": -d.logp.mean().detach(), "mean_K_hat": d.k_hat.mean().detach(), "mean_C_hat": d.c_hat.mean().detach()}
        return loss, d.logp.detach(), info

    def temperature_loss(self, logp: torch.Tensor) -> torch.Tensor:
        """L_α = −E[log α · (log π + H_target)]."""
        return -(self.log_alpha * (logp + self.target_entropy)).mean()

    @torch.no_grad()
    def polyak(self) -> None:
        """θ_targ ← (1 − τ) θ_targ + τ θ, as two multi-tensor ops over every parameter."""
        tau = self.cfg.tau_polyak
        targ = list(self.critic_targ.parameters())
        torch._foreach_mul_(targ, 1 - tau)
        torch._foreach_add_(targ, list(self.critic.parameters()), alpha=tau)

    def compile_losses(self, strict: bool = False) -> None:
        """The critic and actor losses through ``torch.compile`` (``eqrl/compiled.py``; ``strict``: a failed compile
        raises instead of leaving them eager). The update's steps and every loss stay as written above."""
        from eqrl_offline.eqrl.compiled import compiled

        nets = (self.actor, self.critic, self.critic_targ)
        self.critic_loss = compiled(self.critic_loss, strict, nets)
        self.actor_loss = compiled(self.actor_loss, strict, nets)
        self.compile_requested = True

    compile_requested = False  # compile_losses was called

    @property
    def compiled_update(self) -> bool:
        """Whether the updates so far ran compiled losses: both past their first call, neither fallen back."""
        states = [getattr(f, "state", None) for f in (self.critic_loss, self.actor_loss)]
        return all(st is not None and not st["first"] and not st["fell_back"] for st in states)

    def __deepcopy__(self, memo: dict) -> EQRLAgent:
        """A copy of an eager agent; a compiled one is refused (its compiled losses would still run the original's
        networks): copy before :meth:`compile_losses`."""
        if self.compile_requested:
            raise TypeError("a compiled EQRLAgent cannot be copied; copy it before compile_losses()")
        new = type(self).__new__(type(self))
        memo[id(self)] = new
        for k, v in self.__dict__.items():
            setattr(new, k, copy.deepcopy(v, memo))
        return new

    # ---- state for checkpoints ----------------------------------------------------------------------
    def modules(self) -> dict[str, torch.nn.Module]:
        return {"actor": self.actor, "critic": self.critic, "critic_targ": self.critic_targ}

    def optimizers(self) -> dict[str, torch.optim.Optimizer]:
        return {"actor": self.opt_actor, "critic": self.opt_critic, "alpha": self.opt_alpha}
