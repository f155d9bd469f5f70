"""``eqrl train-online --workers N``: the collection waves over N worker processes.

Each worker holds the frozen sampler and its share of the envs (``envs`` split as evenly as it goes). At every wave the
main process sends each worker the acting state (actor and critic weights, observation normalization, running q_std
statistics), a torch seed drawn from the run's generator, and its slice of the wave's episodes. Workers act as in
training (every head sampled, ``collect.CollectSchedule``) through the one elastic loop and send their episodes back.
The main process then feeds every query's q_std into its running statistics, in episode order, and goes on as with
one process: transitions, updates and evals stay there.

With ``--workers 1`` the wave runs in the main process (the path of the committed online reports). A run with N
workers is deterministic for that N, but not equal to one process: each worker's running statistics see only its own
queries during a wave, and its sampling draws come from its own seed. ``--resume`` with the same N continues exactly:
a worker keeps nothing from one wave to the next that the message does not bring (its envs start every episode from
a seeded reset; its torch seed comes from the run's generator, which the checkpoint holds).

A worker that dies is an environment fault naming it (``sim/worker_pool.py``: pid, signal or exit code, exit 3); the
others are ended, and the run's folder is its last checkpoint, whole, for ``--resume``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from eqrl_offline.errors import EqrlError
from eqrl_offline.sim.worker_pool import WorkerPool, report_error


@dataclass
class _Setup:
    spec: object  # online.OnlineSpec
    cameras: dict[str, str]
    envs: int


def acting_state(agent) -> dict:
    """What a worker needs to act as ``agent`` does: weights, normalization, running statistics."""
    return {"actor": {k: v.detach().cpu().clone() for k, v in agent.actor.state_dict().items()},
            "critic": {k: v.detach().cpu().clone() for k, v in agent.critic.state_dict().items()},
            "obs_mean": agent.obs_mean.cpu().clone(), "obs_std": agent.obs_std.cpu().clone(),
            "running": agent.running.state()}


def load_acting_state(agent, state: dict) -> None:
    agent.actor.load_state_dict(state["actor"])
    agent.critic.load_state_dict(state["critic"])
    agent.obs_mean, agent.obs_std = state["obs_mean"], state["obs_std"]
    agent.running.load(state["running"])


def _worker(setup: _Setup, conn) -> None:
    from eqrl_offline.eqrl.agent import EQRLAgent
    from eqrl_offline.sampler import load_sampler
    from eqrl_offline.sim.collect import CollectSchedule, KeptEnv
    from eqrl_offline.sim.elastic_loop import run_episodes
    from eqrl_offline.sim.evaluate import sim_profile

    torch.set_num_threads(1)
    spec = setup.spec
    envs = []
    try:
        sampler = load_sampler(spec.sampler_dir, raw_units=spec.raw_units)
        profile = sim_profile(spec.sim, spec.task, sampler.input_spec, setup.cameras, probe=False, sampler=sampler)
        envs = [profile.make_env() for _ in range(setup.envs)]
        agent = EQRLAgent(spec.cfg, sampler.obs_dim, int(np.prod(sampler.latent_shape)),
                          np.zeros(sampler.obs_dim), np.ones(sampler.obs_dim))
        sched = CollectSchedule(agent, sampler.latent_shape)
    except Exception as e:  # noqa: BLE001 - report to the parent, which decides
        conn.send(("error", report_error(e)))
        return
    conn.send(("ready", None))
    handed = iter(range(10**12))
    try:
        while True:
            msg = conn.recv()
            if msg is None:
                break
            state, episodes, latent_seed, torch_seed = msg
            load_acting_state(agent, state)
            torch.manual_seed(torch_seed)
            try:
                res = run_episodes(lambda: KeptEnv(envs[next(handed) % len(envs)]), profile.reset, sampler, sched,
                                   [episodes], spec.max_steps, latent_seed=latent_seed, log_steps=True)
            except Exception as e:  # noqa: BLE001
                conn.send(("error", report_error(e)))
                continue
            conn.send(("ok", res))
    finally:
        for e in envs:
            e.close()


_RESUME_HINT = "; --out keeps its last checkpoint, and --resume continues it exactly"


class CollectPool:
    """N worker processes that run the waves of :func:`~eqrl_offline.online.loop.train_online`. A worker that dies
    is an :class:`~eqrl_offline.errors.EqrlFault` naming it (``sim/worker_pool.py``); :meth:`close` ends them all."""

    def __init__(self, spec, cameras: dict[str, str], workers: int):
        if workers > spec.envs:
            raise EqrlError("--workers", f"{workers} workers for {spec.envs} envs; expected at most one worker per env")
        shares = [spec.envs // workers + (i < spec.envs % workers) for i in range(workers)]
        self.shares = shares
        self.pool = WorkerPool(_worker, [(_Setup(spec, dict(cameras), n),) for n in shares], "online worker",
                               duplex=True)
        try:
            for i in range(len(shares)):
                self._receive(i)
        except BaseException:
            self.pool.close()
            raise

    def _receive(self, i: int, hint: str = ""):
        kind, payload = self.pool.recv(i, hint)
        if kind == "error":
            if isinstance(payload, EqrlError):
                raise payload
            raise EqrlError(f"online worker {i + 1} of {len(self.shares)}", payload)
        return payload

    def collect(self, agent, wave: list, latent_seed: int, rng: np.random.Generator) -> list:
        """The wave's episodes, each worker its slice (acting as ``agent`` does now), sorted by episode; then every
        query's q_std into ``agent``'s running statistics, in that order."""
        state = acting_state(agent)
        start = 0
        for i, n in enumerate(self.shares):
            self.pool.send(i, (state, wave[start:start + n], latent_seed, int(rng.integers(2**31))), _RESUME_HINT)
            start += n
        results = sorted((r for i in range(len(self.shares)) for r in self._receive(i, _RESUME_HINT)),
                         key=lambda r: r.episode)
        for r in results:
            if r.queries:
                agent.running.update(torch.tensor([q["q_std"] for q in r.queries], dtype=torch.float32))
        return results

    def close(self) -> None:
        self.pool.close()
