"""PPO for the stochastic flow policy (``finetune/stochastic.py``), with group-relative advantages.

Every denoising step is one action of the two-level MDP (DPPO's view): the ratio is taken per step,

    r_i = exp(log π_θ(x_{i+1} | x_i) − log π_old(x_{i+1} | x_i)),

and the loss over a minibatch of chains j and their K steps is

    L = −mean_{j,i} min(r_{j,i} A_j, clip(r_{j,i}, 1 − ε, 1 + ε) A_j) + β · mean_{j,i} KL(π_θ ‖ π_ref)_{j,i},

with π_ref the frozen starting weights (``FlowPolicy.step_logprobs``) and A_j the advantage of the episode the chunk
belongs to. Advantages are group-relative (GRPO; RLinf's GRPO mode): G episodes start from the same env seed, and

    A = (R − mean_G R) / (std_G R + 1e-6),     R = 1[success],

the same for every chunk of an episode. Why not GAE: the reward is the sparse terminal success, and a value head
learned from scratch on a few hundred CPU episodes would be noisier than the group's own mean.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from eqrl_offline.finetune.stochastic import FlowPolicy


def group_advantages(success: np.ndarray, group: int) -> np.ndarray:
    """A = (R − mean_G R)/(std_G R + 1e-6) over consecutive groups of ``group`` episodes (R = success)."""
    r = np.asarray(success, dtype=np.float64).reshape(-1, group)
    return ((r - r.mean(1, keepdims=True)) / (r.std(1, keepdims=True) + 1e-6)).reshape(-1)


def ppo_loss(lp: torch.Tensor, old_lp: torch.Tensor, adv: torch.Tensor, kl: torch.Tensor, clip: float,
             beta: float) -> tuple[torch.Tensor, dict]:
    """−mean min(r A, clip(r, 1 ± ε) A) + β·mean KL, over (B, K) steps; A (B,) broadcast over the chain's steps."""
    ratio = torch.exp(lp - old_lp)
    a = adv[:, None]
    pg = -torch.minimum(ratio * a, ratio.clamp(1.0 - clip, 1.0 + clip) * a).mean()
    loss = pg + beta * kl.mean()
    with torch.no_grad():
        stats = {"pg_loss": float(pg), "kl_ref": float(kl.mean()), "ratio_mean": float(ratio.mean()),
                 "clip_frac": float(((ratio - 1.0).abs() > clip).float().mean()),
                 "approx_kl": float(((ratio - 1.0) - (lp - old_lp)).mean())}
    return loss, stats


@dataclass
class Batch:
    obs_n: torch.Tensor  # (N, obs_dim) normalized states of the queries
    w: torch.Tensor      # (N, K + 1, H, A) the chain noise each query drew
    adv: torch.Tensor    # (N,) its episode's advantage


def update(policy: FlowPolicy, opt: torch.optim.Optimizer, batch: Batch, epochs: int, minibatch: int, clip: float,
           beta: float, max_grad_norm: float, rng: np.random.Generator) -> dict:
    """``epochs`` passes of PPO over the batch in shuffled minibatches; the chains and π_old are those of the weights
    the batch was collected with (recomputed from (o, w): the same function of the same weights)."""
    with torch.no_grad():
        xs = policy.chain(batch.obs_n, batch.w)
        old_lp, _ = policy.step_logprobs(batch.obs_n, xs)
    keep = batch.adv != 0  # a group that all succeeded or all failed carries no signal
    idx_all = np.flatnonzero(keep.numpy())
    params = [p for p in policy.parameters() if p.requires_grad]
    log: list[dict] = []
    for _ in range(epochs):
        order = rng.permutation(idx_all)
        for s in range(0, len(order), minibatch):
            idx = torch.as_tensor(order[s:s + minibatch])
            lp, kl = policy.step_logprobs(batch.obs_n[idx], xs[idx])
            loss, stats = ppo_loss(lp, old_lp[idx], batch.adv[idx], kl, clip, beta)
            if not torch.isfinite(loss):  # a diverged chain: the step is skipped, the weights stay finite
                log.append({**stats, "grad_norm": float("nan"), "skipped": 1.0})
                continue
            opt.zero_grad(set_to_none=True)
            loss.backward()
            stats["grad_norm"] = float(torch.nn.utils.clip_grad_norm_(params, max_grad_norm))
            opt.step()
            log.append({**stats, "skipped": 0.0})
    out = {k: float(np.nanmean([d[k] for d in log])) for k in log[0]} if log else {}
    return {**out, "minibatches": len(log), "chains": int(len(idx_all))}
