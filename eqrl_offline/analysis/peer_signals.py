"""The training-free peers' difficulty signals at the scored expert states, offline: what AAC, DVAC and classifier-steps
would read at each state, beside the critic's q_std and the proxy hardness (``report schedule`` correlates them).

Per state o, at the base cell (K0, C0), with Gaussian latents from a seeded generator:

    aac_spread(o) = mean_{t < C0} σ²_N(t)    σ²_N(t): mean over action dims of the variance across N chunks at K0
                                              (AAC's signal, ``eqrl/peers.agreement_length`` reads its first crossing)
    dvac_var(o)   = mean_{t < C0} σ²_M(t)    σ²_M(t): the same over the last M denoising steps' clean estimates of one
                                              chunk (DVAC's), when the sampler exposes them (``sample_trace``)
    classifier_K(o) = K(o) of a step classifier at level q (classifier-steps), when one is given

A larger spread or variance is a state the peer treats as harder (it executes fewer actions there).
"""

from __future__ import annotations

import numpy as np


def peer_signals(sampler, states: np.ndarray, k0: int, c0: int, samples: int = 4, last: int = 3, seed: int = 0,
                 classifier=None, batch: int = 256) -> dict[str, np.ndarray]:
    """{"aac_spread", "dvac_var" (when the sampler has a trace), "classifier_K" (with ``classifier``)} per state."""
    rng = np.random.default_rng(seed)
    c = min(c0, sampler.horizon)
    aac, dvac = [], []
    for i in range(0, len(states), batch):
        obs = np.asarray(states[i:i + batch], dtype=np.float32)
        b = len(obs)
        rep = np.repeat(obs, samples, axis=0)
        chunks = sampler.sample(rep, sampler.gaussian_latent(rng, b * samples), k0)
        chunks = chunks.reshape(b, samples, sampler.horizon, sampler.action_dim)
        aac.append(chunks[:, :, :c].var(axis=1).mean(axis=(-1, -2)))
        if getattr(sampler, "supports_trace", False) and k0 >= 2:
            _, est = sampler.sample_trace(obs, sampler.gaussian_latent(rng, b), k0)
            dvac.append(est[:, -min(last, k0):, :c].var(axis=1).mean(axis=(-1, -2)))
    out = {"aac_spread": np.concatenate(aac)}
    if dvac:
        out["dvac_var"] = np.concatenate(dvac)
    if classifier is not None:
        out["classifier_K"] = classifier.decide(np.asarray(states, dtype=np.float32), rng).K.astype(float)
    return out
