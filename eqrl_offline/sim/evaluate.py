"""``eqrl eval --sim``: closed-loop evaluation of methods (fixed cells, adaptors) on held-out seeds, local engine.

:class:`EvalSpec` says what to run; :func:`prepare` loads the sampler once, refuses what cannot run and calibrates its
latency; :func:`run_job` runs some waves of every method in one process (the unit of both engines); and
:func:`evaluate_local` deals the waves round-robin to worker processes. The Ray engine (``scale/ray_engine.py``)
takes the same spec and returns the same results; the caller picks the engine.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from eqrl_offline.data.inputs import InputSpec
from eqrl_offline.eqrl.policy_io import adaptor_band, adaptor_digest
from eqrl_offline.eqrl.step_classifier import classifier_digest
from eqrl_offline.errors import EqrlError, first_line
from eqrl_offline.numerics import numerics
from eqrl_offline.sim.cameras import CameraEnv, resolve_cameras, scene_cameras
from eqrl_offline.sim.elastic_loop import Episode, EpisodeResult, plan_waves, run_episodes
from eqrl_offline.sim.metaworld_env import CONTROL_HZ, EVAL_SEED_BASE, make_metaworld, reset_seeded
from eqrl_offline.sim.methods import MethodSpec, bind_task, build_scheduler, check_methods
from eqrl_offline.sim.tasks import task_text

OnDone = Callable[[str, EpisodeResult], None]


@dataclass
class EvalSpec:
    """One evaluation: every method on every episode (``(episode index, env seed)`` pairs)."""

    task: str
    sampler_dir: str
    methods: list[MethodSpec]
    episodes: list[Episode]
    sim: str = "metaworld"
    workers: int = 1
    batch_envs: int = 25
    max_steps: int = 500
    latent_seed: int = 0
    device: str = "cpu"
    log_steps: bool = True
    allow_partial: bool = False
    raw_units: bool = False
    cameras: dict[str, str] = field(default_factory=dict)  # --camera FEATURE=CAMERA (the rest map by name)
    task_text: str | None = None  # --task-text (default: the string eqrl record writes)

    @property
    def waves(self) -> list[list[Episode]]:
        return plan_waves(self.episodes, self.batch_envs)


@dataclass
class EvalJob:
    """What one worker process (or Ray task) runs: every method on some waves."""

    spec: EvalSpec
    waves: list[list[Episode]]
    latency: tuple[float, float] = (0.0, 0.0)
    torch_threads: int = 1


@dataclass
class SimProfile:
    """What differs between simulators: env construction and seeding, control rate, step limit, action and
    observation sizes."""

    make_env: Callable
    reset: Callable
    control_hz: float
    max_steps: int = field(default=10**9)
    action_dim: int | None = None
    obs_dim: int | None = None
    cameras: dict[str, str] = field(default_factory=dict)  # the policy's image feature -> the scene camera rendering it
    task_text: str | None = None  # the string a language-conditioned policy reads
    env_info: dict = field(default_factory=dict)  # a LeRobot env's observation type and row layout (for viz replay)


def sim_profile(sim: str, task: str, inputs: InputSpec | None = None, cameras: dict[str, str] | None = None,
                text: str | None = None, probe: bool = True, sampler=None) -> SimProfile:
    """The simulator's profile; for a policy that takes camera frames or the task string (``inputs``) its envs render
    the cameras (``cameras``: feature -> scene camera, the rest by name) and give the task string ``text`` (default:
    the one ``record`` writes). A probe env renders every camera once here, so a renderer that cannot start (no EGL,
    a size past the off-screen buffer) is refused before any rollout; ``probe=False`` takes ``cameras`` as the mapping
    a probe already resolved and checked (eval's workers, after :func:`prepare`). ``lerobot`` (LeRobot's own envs,
    ``sim/lerobot_env.py``) needs the ``sampler``: the env's observation type is chosen for the inputs it takes."""
    if sim == "lerobot":
        return _lerobot_profile(task, sampler, cameras, text, probe)
    if sim == "aloha":
        from eqrl_offline.sim.aloha_env import (
            ALOHA_HZ,
            ALOHA_MAX_STEPS,
            OBJECT_DIMS,
            check_aloha,
            check_task,
            make_aloha,
            reset_aloha,
        )

        check_task(task)
        if inputs is not None and not inputs.empty:
            raise EqrlError("--sampler", "the policy takes camera frames or a task string; the aloha profile renders "
                                         "no cameras yet (metaworld does)")
        check_aloha()
        return SimProfile(lambda: make_aloha(task), reset_aloha, ALOHA_HZ, ALOHA_MAX_STEPS, action_dim=14,
                          obs_dim=14 + OBJECT_DIMS[task])
    if inputs is None or inputs.empty:
        return SimProfile(lambda: make_metaworld(task), reset_seeded, CONTROL_HZ, action_dim=4, obs_dim=39)
    text = task_text(task) if text is None else text
    if not probe:
        mapping = dict(cameras or {})
        return SimProfile(lambda: CameraEnv(make_metaworld(task), mapping, inputs, text), reset_seeded, CONTROL_HZ,
                          action_dim=4, obs_dim=39, cameras=mapping, task_text=text if inputs.task else None)
    probe = make_metaworld(task)
    try:
        mapping = resolve_cameras(inputs, dict(cameras or {}), scene_cameras(probe), f"metaworld:{task}")
        cam = CameraEnv(probe, mapping, inputs, text)
        reset_seeded(cam, EVAL_SEED_BASE)
        cam.policy_inputs()
    except EqrlError:
        raise
    except Exception as e:  # noqa: BLE001 - MuJoCo / EGL raise several types when rendering cannot start
        raise EqrlError("--camera", f"rendering {', '.join(sorted(set(mapping.values())))} failed ({type(e).__name__}: "
                                    f"{first_line(e, 120)}); headless rendering needs MUJOCO_GL=egl") from None
    finally:
        probe.close()
    return SimProfile(lambda: CameraEnv(make_metaworld(task), mapping, inputs, text), reset_seeded, CONTROL_HZ,
                      action_dim=4, obs_dim=39, cameras=mapping, task_text=text if inputs.task else None)


def _lerobot_profile(task: str, sampler, cameras: dict[str, str] | None, text: str | None, probe: bool) -> SimProfile:
    from eqrl_offline.sim.lerobot_env import LeRobotSimEnv, reset_lerobot, resolve

    if sampler is None:
        raise ValueError("a lerobot profile needs the sampler")
    if cameras:
        raise EqrlError("--camera", "a LeRobot env gives its own cameras' frames, under the feature names it maps them to")
    setup = resolve(task, getattr(sampler, "obs_parts", None), sampler.input_spec, sampler.obs_dim, sampler.action_dim)
    env, cap = None, 10**9
    try:
        if probe:  # one reset: an env that cannot start (EGL, assets) is refused before any rollout
            env = LeRobotSimEnv(setup, text)
            cap = env.max_steps
            reset_lerobot(env, EVAL_SEED_BASE)
            if not sampler.input_spec.empty:
                env.policy_inputs()
    except EqrlError:
        raise
    except Exception as e:  # noqa: BLE001 - the env packages raise many types when they cannot start
        raise EqrlError("--sim", f"lerobot:{task} could not start ({type(e).__name__}: {first_line(e, 120)})") from None
    finally:
        if env is not None:
            env.close()
    return SimProfile(lambda: LeRobotSimEnv(setup, text, lazy=True), reset_lerobot, setup.control_hz, cap,
                      action_dim=setup.action_dim, obs_dim=setup.obs_dim,
                      task_text=text if sampler.input_spec.task else None,
                      env_info={"obs_type": setup.obs_type, "obs_parts": setup.obs_parts})


def _check_finished(sampler_dir: Path, allow_partial: bool) -> None:
    """A sampler folder that ``eqrl finetune`` is still writing (its finetune.json says ``final: false``) is refused
    unless ``--allow-partial``; each of its checkpoints/ is a finished sampler."""
    from eqrl_offline.fsutil import read_json_object

    rec = sampler_dir / "finetune.json"
    if allow_partial or not rec.is_file():
        return
    doc = read_json_object(rec)
    if doc.get("final") is False:
        target = (doc.get("settings") or {}).get("env_steps")
        raise EqrlError(sampler_dir, f"an unfinished fine-tuning run (env step {doc.get('env_steps')} of {target}); "
                                     "finish it with 'eqrl finetune --resume', evaluate one of its checkpoints/, or "
                                     "pass --allow-partial")


def eval_seeds(episodes: int, seed: int = 0) -> list[Episode]:
    """Held-out evaluation seeds: episode i of eval seed s uses env seed EVAL_SEED_BASE + 10_000·s + i."""
    return [(i, EVAL_SEED_BASE + 10_000 * seed + i) for i in range(episodes)]


def episode_list(episodes: int, seeds: list[int]) -> list[Episode]:
    """The episodes of several eval seeds, numbered 0.. in order (seed by seed)."""
    seeds_ = [s for seed in seeds for _, s in eval_seeds(episodes, seed)]
    return list(enumerate(seeds_))


def calibrate_latency(sampler, ks=(1, 15), repeats: int = 20) -> tuple[float, float]:
    """Fit batch-1 query latency ≈ a + b·K (seconds) from timed samples at the given K."""
    obs = np.zeros((1, sampler.obs_dim), dtype=np.float32)
    w = sampler.zero_latent(1)
    inputs = sampler.input_spec.dummy(1)
    times = []
    for k in ks:
        sampler.sample(obs, w, k, inputs)  # warm-up
        t0 = time.perf_counter()
        for _ in range(repeats):
            sampler.sample(obs, w, k, inputs)
        times.append((time.perf_counter() - t0) / repeats)
    b = (times[1] - times[0]) / (ks[1] - ks[0])
    a = times[0] - b * ks[0]
    return max(a, 0.0), max(b, 1e-9)


def prepare(spec: EvalSpec) -> tuple[EvalSpec, dict]:
    """Load the sampler once, refuse what cannot run (before any rollout), calibrate the latency model.

    Returns the spec with the simulator's step limit applied and the ``info`` of the summary."""
    import torch

    from eqrl_offline.sampler import load_sampler

    if not spec.episodes:
        raise EqrlError("--episodes", "no episode to run; expected at least 1")
    if not spec.methods:
        raise EqrlError("--method", "no method given; pass --method base (repeatable) or --fixed-grid")
    if spec.sim == "lerobot":  # the env first: loading a policy can take minutes
        from eqrl_offline.sim.lerobot_env import check_spec

        check_spec(spec.task)
    sampler = load_sampler(spec.sampler_dir, device=spec.device, raw_units=spec.raw_units)
    _check_finished(Path(spec.sampler_dir), spec.allow_partial)
    profile = sim_profile(spec.sim, spec.task, sampler.input_spec, spec.cameras, spec.task_text, sampler=sampler)
    if sampler.input_spec.empty and spec.cameras:
        raise EqrlError("--camera", f"sampler {sampler.sampler_id} takes no camera frames")
    spec = replace(spec, max_steps=min(spec.max_steps, profile.max_steps), cameras=profile.cameras)  # resolved, checked
    for what, mine, env in (("action", sampler.action_dim, profile.action_dim), ("state", sampler.obs_dim, profile.obs_dim)):
        if env is not None and mine != env:
            raise EqrlError("--sampler", f"{spec.sampler_dir}: sampler {sampler.sampler_id} has {what} dim {mine}; "
                                         f"{spec.sim}:{spec.task} needs {env}")
    if spec.sim == "lerobot" and getattr(sampler, "native_cell", None):  # base: the policy as lerobot-eval runs it
        k0, c0 = sampler.native_cell
        spec = replace(spec, methods=[replace(m, K=k0, C=c0) if m.name in ("base", "base-zero") else m
                                      for m in spec.methods])
    spec = replace(spec, methods=bind_task(spec.methods, spec.task))
    check_methods(spec.methods, sampler)
    for m in spec.methods:  # an adaptor for another sampler, or unfinished, is refused here, not in a worker
        build_scheduler(m, sampler, spec.allow_partial)
    torch.set_num_threads(1)
    a, b = calibrate_latency(sampler)
    info = {"latency_s_intercept": a, "latency_s_per_nfe": b, "interrupted": False, "sampler_id": sampler.sampler_id,
            "control_hz": profile.control_hz, "adaptors": {m.name: adaptor_digest(m.adaptor) for m in spec.methods if m.adaptor},
            "schedules": {m.name: m.schedule for m in spec.methods if m.adaptor},
            "budget_bands": {m.name: band for m in spec.methods if m.adaptor and (band := adaptor_band(m.adaptor))},
            "classifiers": {m.name: classifier_digest(m.classifier[0]) for m in spec.methods if m.classifier},
            "numerics": numerics(),
            **({"cameras": profile.cameras} if profile.cameras else {}),
            **({"lerobot_env": profile.env_info} if profile.env_info else {}),
            **({"task_text": profile.task_text} if profile.task_text is not None else {})}
    return spec, info


def run_job(job: EvalJob, on_done: OnDone | None = None) -> dict[str, list[EpisodeResult]]:
    import torch

    from eqrl_offline.sampler import load_sampler

    spec = job.spec
    torch.set_num_threads(job.torch_threads)
    sampler = load_sampler(spec.sampler_dir, device=spec.device, raw_units=spec.raw_units)
    a, b = job.latency
    profile = sim_profile(spec.sim, spec.task, sampler.input_spec, spec.cameras, spec.task_text, probe=False,
                          sampler=sampler)
    out: dict[str, list[EpisodeResult]] = {}
    for m in spec.methods:
        sched = build_scheduler(m, sampler, spec.allow_partial)
        out[m.name] = run_episodes(
            profile.make_env, profile.reset, sampler, sched, job.waves, spec.max_steps,
            latent_seed=spec.latent_seed, log_steps=spec.log_steps,
            on_done=(lambda r, n=m.name: on_done(n, r)) if on_done else None,
            latency_model=lambda k: a + b * k,
        )
    return out


def _worker(job: EvalJob, conn) -> None:
    from eqrl_offline.sim.worker_pool import report_error

    try:
        run_job(job, lambda name, r: conn.send(("done", name, r)))
    except (BrokenPipeError, ConnectionResetError):
        raise  # the main process is gone: nothing to report to
    except Exception as e:  # noqa: BLE001 - report to the parent, which decides
        conn.send(("error", None, report_error(e)))
        return
    conn.send(("end", None, None))


def deal_waves(waves: list[list[Episode]], workers: int) -> list[list[list[Episode]]]:
    """Whole waves dealt round-robin to ``workers``; a wave's numbers depend on the wave alone, so any number of
    workers (or Ray tasks) gives the same results."""
    return [waves[i::workers] for i in range(workers)]


def evaluate_local(spec: EvalSpec, on_done: OnDone | None = None, address: str | None = None) -> tuple[dict, dict]:
    """Run every method on every episode, over ``spec.workers`` processes (one process: in this one).

    On Ctrl-C the episodes finished so far are returned with ``info["interrupted"] = True``."""
    if address:
        raise EqrlError("--address", "is for --engine ray; the local engine runs on this machine")
    spec, info = prepare(spec)
    results: dict[str, list[EpisodeResult]] = {m.name: [] for m in spec.methods}

    def collect(name, r):
        results[name].append(r)
        if on_done:
            on_done(name, r)

    latency = (info["latency_s_intercept"], info["latency_s_per_nfe"])
    jobs = [EvalJob(spec, share, latency) for share in deal_waves(spec.waves, spec.workers) if share]
    try:
        if len(jobs) == 1:
            run_job(jobs[0], collect)
        else:
            _run_pool(jobs, collect)
    except KeyboardInterrupt:
        info["interrupted"] = True
    for name in results:
        results[name].sort(key=lambda r: r.episode)
    info["episodes_finished"] = {n: len(r) for n, r in results.items()}
    return results, info


def _run_pool(jobs: list[EvalJob], collect: OnDone) -> None:
    """The jobs over one worker process each (``sim/worker_pool.py``); every finished episode goes to ``collect`` as it
    comes. A worker that dies is an :class:`~eqrl_offline.errors.EqrlFault` naming it, and the others are ended."""
    from eqrl_offline.sim.worker_pool import WorkerPool

    pool = WorkerPool(_worker, [(j,) for j in jobs], "eval worker")
    try:
        working = list(range(len(jobs)))
        while working:
            i, (kind, name, payload) = pool.recv_any(working, "; the eval writes nothing")
            if kind == "done":
                collect(name, payload)
            elif kind == "end":
                working.remove(i)
                pool.finished(i)
            elif isinstance(payload, EqrlError):
                raise payload
            else:
                raise EqrlError(f"eval worker {i + 1} of {len(jobs)}", payload)
    finally:
        pool.close()
