"""Ground-truth difficulty in simulation: branch one query of the base policy (the paper-table issue, §5).

A state is the simulator at query j of a held-out base episode (the base schedule (K0, C0) with Gaussian w). It is
restored exactly by resetting with the episode's seed and replaying the actions the episode executed before t_j
(MuJoCo is deterministic; :func:`branch_rollouts` checks the replayed observation against the logged one). From
there, query j runs at a branch schedule (K, C) and every later query at (K0, C0), to the end of the episode's step
budget, ``rollouts`` times with fresh latent noise. p_b(o) is the success rate of branch b at state o:

    k_min = (K_min, C0)   base = (K0, C0)   k_max = (K_max, C0)   c_min = (K0, C_min)   c_max = (K0, C_max)

Every branch of every state runs through the one elastic loop (:func:`sim.elastic_loop.run_episodes`): a wave is the
``rollouts`` runs of one (state, branch); :class:`BranchSchedule` gives each wave its first cell.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from eqrl_offline.eqrl.policy import FixedSchedule, QueryDecision
from eqrl_offline.errors import EqrlError
from eqrl_offline.sim.elastic_loop import Episode, EpisodeResult, run_episodes

BRANCHES = ("k_min", "base", "k_max", "c_min", "c_max")


def branch_cells(k0: int, c0: int, k_min: int, k_max: int, c_min: int, c_max: int) -> dict[str, tuple[int, int]]:
    """The (K, C) of the branched query, per branch."""
    return {"k_min": (k_min, c0), "base": (k0, c0), "k_max": (k_max, c0), "c_min": (k0, c_min), "c_max": (k0, c_max)}


@dataclass
class BranchState:
    """Where a branch starts: episode ``episode`` (env seed ``seed``) at step ``t`` (query ``j``), the actions it
    executed before t, and the observation logged there."""

    episode: int
    seed: int
    j: int
    t: int
    actions: np.ndarray
    obs: np.ndarray
    base_success: bool


@dataclass
class BranchSpec:
    task: str
    sampler_dir: str
    cells: dict[str, tuple[int, int]]
    k0: int
    c0: int
    rollouts: int = 8
    max_steps: int = 500
    workers: int = 1
    latent_seed: int = 0
    sim: str = "metaworld"
    raw_units: bool = False
    cameras: dict[str, str] = field(default_factory=dict)  # --camera FEATURE=CAMERA for an image policy


class BranchSchedule:
    """The first query of each wave at that wave's cell, every later one at (K0, C0), w Gaussian throughout.

    The elastic loop calls :meth:`reset` once at the start of every wave, in order; wave i takes ``firsts[i]``."""

    name = "branch"

    def __init__(self, sampler, firsts: list[tuple[int, int]], k0: int, c0: int):
        self.base = FixedSchedule(k0, c0, "gaussian", sampler)
        self.firsts, self.wave, self.first_pending = firsts, -1, False

    def reset(self) -> None:
        self.wave += 1
        self.first_pending = True

    def decide(self, obs: np.ndarray, rng: np.random.Generator) -> QueryDecision:
        d = self.base.decide(obs, rng)
        if self.first_pending:  # every rollout of the wave asks at its step 0, together
            k, c = self.firsts[self.wave]
            d.K, d.C = np.full(len(obs), k), np.full(len(obs), c)
            self.first_pending = False
        return d


class _Budgeted:
    """An env that truncates after the steps its episode had left at the branch point."""

    def __init__(self, env):
        self.env, self.left = env, 0

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.left -= 1
        return obs, reward, terminated, truncated or self.left <= 0, info

    def policy_inputs(self):
        return self.env.policy_inputs()

    def want_frames(self, needed: bool) -> None:
        want = getattr(self.env, "want_frames", None)
        if want is not None:
            want(needed)

    def close(self) -> None:
        self.env.close()


def base_episodes(spec: BranchSpec, episodes: list[Episode], sampler=None) -> list[EpisodeResult]:
    """The held-out base episodes (every step logged), in this process (``sampler``: already loaded, else loaded)."""
    from eqrl_offline.sampler import load_sampler
    from eqrl_offline.sim.evaluate import sim_profile

    sampler = sampler or load_sampler(spec.sampler_dir, raw_units=spec.raw_units)
    prof = sim_profile(spec.sim, spec.task, sampler.input_spec, spec.cameras, sampler=sampler)
    sched = FixedSchedule(spec.k0, spec.c0, "gaussian", sampler, name="base")
    return run_episodes(prof.make_env, prof.reset, sampler, sched, [episodes], spec.max_steps,
                        latent_seed=spec.latent_seed, log_steps=True)


def branch_states(results: list[EpisodeResult], per_episode: int | None = None) -> list[BranchState]:
    """Every query point of every base episode (the first ``per_episode`` of each, if given)."""
    out = []
    for r in results:
        if r.failure:
            continue
        actions = np.stack([s["action"] for s in r.steps]) if r.steps else np.zeros((0, 0), np.float32)
        for q in r.queries[:per_episode]:
            t = int(q["t"])
            out.append(BranchState(r.episode, r.seed, int(q["j"]), t, actions[:t], r.steps[t]["obs"], r.success))
    return out


def _replay_reset(table: dict[int, BranchState], reset_env):
    def reset(env: _Budgeted, key: int) -> np.ndarray:
        st = table[key]
        obs = reset_env(env.env, st.seed)
        for i, a in enumerate(st.actions):
            env.want_frames(i == len(st.actions) - 1)  # the branch's first query reads the last step's frames
            obs = env.env.step(a)[0]
        if not np.allclose(np.asarray(obs, np.float32), st.obs, atol=1e-5):
            raise EqrlError("--sim", f"replaying episode {st.episode} to step {st.t} did not restore its state "
                                     "(the simulator is not deterministic under reset and replay)")
        env.left = env.max_steps - st.t
        return obs
    return reset


def _pool_worker(share: tuple, conn) -> None:
    from eqrl_offline.sim.worker_pool import report_error

    try:
        rows = _work(share)
    except (BrokenPipeError, ConnectionResetError):
        raise  # the main process is gone: nothing to report to
    except Exception as e:  # noqa: BLE001 - report to the parent, which decides
        conn.send(("error", report_error(e)))
        return
    conn.send(("rows", rows))


def _run_pool(shares: list[tuple]) -> list:
    """The shares over one worker process each (``sim/worker_pool.py``): a worker that dies is an
    :class:`~eqrl_offline.errors.EqrlFault` naming it, and the others are ended (no wait on a killed worker's task)."""
    from eqrl_offline.sim.worker_pool import WorkerPool

    pool = WorkerPool(_pool_worker, [(s,) for s in shares], "sensitivity worker")
    parts: dict[int, list] = {}
    try:
        while len(parts) < len(shares):
            i, (kind, payload) = pool.recv_any([j for j in range(len(shares)) if j not in parts],
                                               "; the sensitivity report is not written")
            pool.finished(i)
            if kind == "error":
                raise payload if isinstance(payload, EqrlError) else EqrlError(f"sensitivity worker {i + 1}", payload)
            parts[i] = payload
    finally:
        pool.close()
    return [row for i in range(len(shares)) for row in parts[i]]


def _work(args) -> list[tuple[int, float]]:
    spec, states, waves, firsts = args
    import torch

    from eqrl_offline.sampler import load_sampler
    from eqrl_offline.sim.evaluate import sim_profile

    torch.set_num_threads(1)
    sampler = load_sampler(spec.sampler_dir, raw_units=spec.raw_units)
    prof = sim_profile(spec.sim, spec.task, sampler.input_spec, spec.cameras, sampler=sampler)
    table = {key: states[key // 1000 // len(BRANCHES)] for wave in waves for _, key in wave}

    def make_env():
        env = _Budgeted(prof.make_env())
        env.max_steps = spec.max_steps
        return env

    sched = BranchSchedule(sampler, firsts, spec.k0, spec.c0)
    res = run_episodes(make_env, _replay_reset(table, prof.reset), sampler, sched, waves, spec.max_steps,
                       latent_seed=spec.latent_seed, log_steps=False)
    if sched.wave != len(waves) - 1:
        raise EqrlError("branch", f"{sched.wave + 1} waves were reset, {len(waves)} were run")
    bad = next((r.failure for r in res if r.failure.startswith("reset raised")), None)
    if bad:  # the loop ends such an episode as a failure; a state that cannot be restored is no ground truth
        raise EqrlError("--sim", bad.removeprefix("reset raised EqrlError: ").removeprefix("--sim: "))
    return [(r.seed, float(r.success)) for r in res]


def branch_rollouts(spec: BranchSpec, states: list[BranchState]) -> np.ndarray:
    """Success rate p[state, branch] (branches in :data:`BRANCHES` order) over ``spec.rollouts`` rollouts each."""
    return branch_outcomes(spec, states).mean(axis=2)


def branch_outcomes(spec: BranchSpec, states: list[BranchState]) -> np.ndarray:
    """Success of every rollout: outcome[state, branch, rollout] (0 or 1).

    Rollout r of branch b at state i has key (i·|B| + b)·1000 + r (its latent rng is keyed on the wave's first key),
    so the numbers do not depend on how the waves are dealt to ``spec.workers`` processes."""
    if spec.rollouts < 1 or spec.rollouts >= 1000:
        raise EqrlError("--rollouts", f"expected 1..999 rollouts per branch, got {spec.rollouts}")
    waves, firsts = [], []
    for i in range(len(states)):
        for b, name in enumerate(BRANCHES):
            base = (i * len(BRANCHES) + b) * 1000
            waves.append([(base + r, base + r) for r in range(spec.rollouts)])
            firsts.append(spec.cells[name])
    shares = [(spec, states, waves[w::spec.workers], firsts[w::spec.workers]) for w in range(spec.workers)]
    shares = [s for s in shares if s[2]]
    rows = _work(shares[0]) if len(shares) == 1 else _run_pool(shares)
    out = np.zeros((len(states), len(BRANCHES), spec.rollouts))
    for key, success in rows:
        out[key // 1000 // len(BRANCHES), key // 1000 % len(BRANCHES), key % 1000] = success
    return out
