"""Several training seeds in one process (issue: a table of 10 seeds), measured against one process per seed.

S agents of one configuration are stacked into one batched model with ``torch.func``: their parameters get a
leading seed axis (``stack_module_state``), and each loss of the SAC update (``EQRLAgent.critic_loss`` /
``actor_loss``, the very functions a single run uses) is evaluated for all seeds at once by ``vmap`` over
``functional_call``, with its gradient by ``torch.func.grad``. Adam is elementwise, so one fused Adam over the
stacked tensors is S independent Adams; the temperature's gradient −E[log π + H_target] is taken per seed directly.
Each seed draws its own noise (``randomness="different"``), so a batched seed is an independent run, not a copy of the
separate run with that seed: the same math, other random draws.

``bench`` times S seeds batched in one process against S separate processes (each one seed, the same update, the
machine's cores shared between them), side by side in one run → ``reports/seed-batch-bench.md/.json``.
"""

from __future__ import annotations

import argparse
import copy
import multiprocessing as mp
import time
from pathlib import Path

import numpy as np
import torch
from torch import nn
from torch.func import functional_call, grad, stack_module_state, vmap

from eqrl_offline.fsutil import write_json_atomic, write_text_atomic


class _Losses(nn.Module):
    """One agent's learnable state as one module, whose forward is one of its losses (``which``)."""

    def __init__(self, agent):
        super().__init__()
        self.agent = [agent]  # a list: the agent is not a submodule; its networks are these modules
        self.actor, self.critic, self.critic_targ = agent.actor, agent.critic, agent.critic_targ
        self.log_alpha = nn.Parameter(agent.log_alpha.detach().clone())

    def forward(self, b: dict, which: str):
        a = self.agent[0]
        a.log_alpha = self.log_alpha  # the agent's losses read α through it (swapped per seed by functional_call)
        if which == "critic":
            return a.critic_loss(b)[0]
        loss, logp, _ = a.actor_loss(b)
        return loss, logp


class SeedBatch:
    """S agents (one per seed) updated together: the SAC update of ``eqrl.train.sac_update`` with a seed axis."""

    def __init__(self, agents: list):
        self.template = _Losses(copy.deepcopy(agents[0]))
        self.template.to("meta")
        mods = [_Losses(a) for a in agents]
        params, buffers = stack_module_state(mods)
        self.params = {k: nn.Parameter(v) for k, v in params.items()}
        self.buffers = buffers
        self.agent = agents[0]
        cfg = agents[0].cfg
        group = {"critic.": cfg.lr_critic, "actor.": cfg.lr_actor, "log_alpha": cfg.lr_temp}
        self.names = {g: [k for k in self.params if k.startswith(g)] for g in group}
        self.opts = {g: torch.optim.Adam([self.params[k] for k in ks], lr=group[g], fused=True) for g, ks in self.names.items()}
        self.targets = [k for k in self.params if k.startswith("critic_targ.")]
        self.target_entropy = agents[0].target_entropy
        self.tau = cfg.tau_polyak

        def loss(p, bufs, b, which):
            return functional_call(self.template, (p, bufs), (b, which))

        self._critic_grad = vmap(grad(lambda p, bufs, b: loss(p, bufs, b, "critic")), randomness="different")
        self._actor_grad = vmap(grad(lambda p, bufs, b: loss(p, bufs, b, "actor"), has_aux=True), randomness="different")

    def _step(self, group: str, grads: dict) -> None:
        for k in self.names[group]:
            self.params[k].grad = grads[k]
        self.opts[group].step()

    def update(self, batches: dict[str, torch.Tensor]) -> None:
        """One SAC update of every seed; ``batches``: each field with a leading seed axis (S, B, ...)."""
        p = {k: v.detach() for k, v in self.params.items()}
        self._step("critic.", self._critic_grad(p, self.buffers, batches))
        p = {k: v.detach() for k, v in self.params.items()}
        grads, logp = self._actor_grad(p, self.buffers, batches)
        self._step("actor.", grads)
        # L_α = −E[log α · (log π + H_target)]:  ∂/∂ log α = −E[log π + H_target], per seed
        self._step("log_alpha", {"log_alpha": -(logp + self.target_entropy).mean(-1)})
        with torch.no_grad():  # θ_targ ← (1 − τ) θ_targ + τ θ, as two multi-tensor ops
            targ = [self.params[k] for k in self.targets]
            torch._foreach_mul_(targ, 1 - self.tau)
            torch._foreach_add_(targ, [self.params["critic." + k.removeprefix("critic_targ.")] for k in self.targets],
                                alpha=self.tau)


def _agents(seeds: list[int], w_dim: int = 200):
    from eqrl_offline.eqrl.agent import EQRLAgent
    from eqrl_offline.eqrl.config import build_config

    cfg = build_config("metaworld", overrides=["num_qs=10", "batch=256"])
    out = []
    for s in seeds:
        torch.manual_seed(s)
        a = EQRLAgent(cfg, 39, w_dim, np.zeros(39), np.ones(39))
        a.critic_targ.requires_grad_(True)  # stacked with the rest; its "gradient" is never taken
        out.append(a)
    return out


def _batch(n: int, w_dim: int, seed: int) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return {"obs": torch.randn(n, 39, generator=g), "u": torch.rand(n, w_dim + 2, generator=g) * 2 - 1,
            "reward": torch.randn(n, generator=g), "next_obs": torch.randn(n, 39, generator=g),
            "length": torch.full((n,), 20.0), "done": torch.zeros(n)}


def batched_rate(s: int, seconds: float, threads: int) -> float:
    """Seed-updates/s of S seeds in one process (``threads`` torch threads)."""
    torch.set_num_threads(threads)
    sb = SeedBatch(_agents(list(range(s))))
    bs = [_batch(256, 200, i) for i in range(s)]
    b = {k: torch.stack([x[k] for x in bs]) for k in bs[0]}
    for _ in range(2):
        sb.update(b)
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        sb.update(b)
        n += 1
    return s * n / (time.perf_counter() - t0)


def _one_process(seed: int, seconds: float, start, q) -> None:
    from eqrl_offline.eqrl.train import sac_update

    torch.set_num_threads(1)
    (a,) = _agents([seed])
    b = _batch(256, 200, seed)
    sac_update(a, b)
    start.wait()
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        sac_update(a, b)
        n += 1
    q.put(n / (time.perf_counter() - t0))


def processes_rate(s: int, seconds: float) -> float:
    """Seed-updates/s of S separate processes, one seed each (1 torch thread each), started together."""
    ctx = mp.get_context("spawn")
    start, q = ctx.Barrier(s + 1), ctx.Queue()
    procs = [ctx.Process(target=_one_process, args=(i, seconds, start, q)) for i in range(s)]
    for p in procs:
        p.start()
    start.wait()
    rates = [q.get() for _ in procs]
    for p in procs:
        p.join()
    return float(sum(rates))


def bench(seeds: list[int], seconds: float, threads: int) -> dict:
    rows = {}
    for s in seeds:
        one = batched_rate(s, seconds, threads)
        sep = processes_rate(s, seconds)
        rows[str(s)] = {"batched_seed_updates_per_s": one, "processes_seed_updates_per_s": sep, "ratio": one / sep}
    return {"seeds": rows, "threads_batched": threads, "seconds": seconds, "torch": torch.__version__,
            "setting": "metaworld preset: M = 10, batch 256, hidden 128, 200-d latent"}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="2,4,10", help="the S values to measure")
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--threads", type=int, default=2, help="torch threads of the batched process")
    ap.add_argument("--report-dir", default="reports")
    a = ap.parse_args()
    doc = bench([int(x) for x in a.seeds.split(",")], a.seconds, a.threads)
    out = Path(a.report_dir)
    out.mkdir(parents=True, exist_ok=True)
    write_json_atomic(out / "seed-batch-bench.json", doc)
    lines = ["# Several seeds in one process", "",
             f"SAC seed-updates/s ({doc['setting']}): S seeds stacked into one batched model (`torch.func`: vmap of the "
             f"update's own losses, one fused Adam; {a.threads} torch threads) against S separate processes of one "
             f"seed each (1 thread each), on the same cores, measured in one run ({a.seconds:g} s each).", "",
             "| S | batched, one process | S processes | ratio |", "|---|---|---|---|"]
    for s, r in doc["seeds"].items():
        lines.append(f"| {s} | {r['batched_seed_updates_per_s']:.1f} | {r['processes_seed_updates_per_s']:.1f} | "
                     f"**{r['ratio']:.2f}x** |")
    write_text_atomic(out / "seed-batch-bench.md", "\n".join(lines) + "\n")
    print(" ".join(f"S={s}: {r['ratio']:.2f}x" for s, r in doc["seeds"].items()))


if __name__ == "__main__":
    main()
