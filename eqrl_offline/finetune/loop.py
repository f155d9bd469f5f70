"""``eqrl finetune``: RL fine-tuning of the built-in flow policy's own weights in the simulator (the paper's NOISE and
SDE rows; ``finetune/stochastic.py`` for the two methods, ``finetune/ppo.py`` for the update).

Each collection is one wave of ``groups × group`` episodes through the one elastic loop, at the fixed cell (K, C):
``group`` episodes share an env seed (the group of the group-relative advantage), every chunk is sampled from the
stochastic chain. Then ``epochs`` PPO passes over its chunks. Every ``eval_every`` env steps a checkpoint is kept and
evaluated as the papers evaluate: the deterministic ODE sampler of the weights as they stand, at the same (K, C), with
w ~ N(0, I), on held-out seeds; the curve gives success and Rel. NFE against env steps, and its AUC.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch

from eqrl_offline.errors import EqrlError
from eqrl_offline.finetune.ppo import Batch, group_advantages, update
from eqrl_offline.finetune.stochastic import METHODS, ChainSchedule, FlowPolicy, StochasticSampler

TRAIN_SEED_BASE = 700_000  # fine-tuning episodes: apart from recording, online-training and held-out eval seeds


@dataclass
class FinetuneConfig:
    """The method and its knobs (``--set key=value``); defaults from RLinf / ReinFlow where they apply."""

    method: str = "flow-sde"
    k: int = 10                 # (K, C): the cell the policy runs and is fine-tuned at (--base)
    c: int = 20
    noise_level: float = 0.1    # flow-sde: a in σ_τ = a·√(τ/(1 − τ)) (RLinf's noise_level is 0.5: too much here)
    sigma_min: float = 0.08     # flow-noise: σ_φ ∈ [σ_min, σ_max] in normalized action units (ReinFlow's state tasks)
    sigma_max: float = 0.16
    group: int = 8              # episodes per env seed (the group-relative baseline)
    groups: int = 2             # env seeds per collection
    epochs: int = 4             # PPO passes per collection
    minibatch: int = 64         # chains per minibatch
    clip: float = 0.1           # PPO ratio clip ε, per denoising step
    kl: float = 0.01            # β of the KL to the starting weights
    lr: float = 1e-5            # velocity net
    noise_lr: float = 3e-4      # noise net (flow-noise)
    max_grad_norm: float = 1.0
    seed: int = 0


OWN_FLAGS = ("method", "k", "c", "seed", "noise_level")  # keys set by their own options, not by --set


def built_in_horizon(folder: Path) -> int:
    """The horizon H of a built-in flow sampler folder (``eqrl train-base``); any other policy folder is refused
    without loading anything of it."""
    from eqrl_offline.fsutil import read_json_object

    cfg_path = Path(folder) / "config.json"
    raw = read_json_object(cfg_path) if cfg_path.is_file() else {}
    if raw.get("kind") != "eqrl-flow":
        what = f"a {raw['type']} policy folder" if isinstance(raw.get("type"), str) else "not a built-in flow sampler"
        raise EqrlError(folder, f"is {what}; fine-tuning runs on the built-in flow sampler ('eqrl train-base'): a LeRobot "
                                "policy (pi0, SmolVLA, diffusion) needs a GPU to fine-tune and is not supported")
    h = raw.get("horizon")
    if not isinstance(h, int) or isinstance(h, bool) or h < 1:
        raise EqrlError(cfg_path, f"horizon is {h!r}; expected an integer >= 1")
    return h


def build_finetune_config(method: str, base: tuple[int, int], overrides: list[str], seed: int,
                          noise_level: float | None = None) -> FinetuneConfig:
    """The config from --method, --base, --seed, --noise-level (default: the config's) and ``--set key=value`` pairs;
    an unknown key or a bad value is named."""
    fields = {f: type(v) for f, v in asdict(FinetuneConfig()).items()}
    kw: dict = {"method": method, "k": base[0], "c": base[1], "seed": seed,
                **({"noise_level": noise_level} if noise_level is not None else {})}
    for pair in overrides:
        key, sep, raw = pair.partition("=")
        if not sep or key not in fields or key in OWN_FLAGS:
            known = ", ".join(k for k in fields if k not in OWN_FLAGS)
            raise EqrlError("--set", f"{pair!r}; expected key=value with key one of {known}")
        try:
            kw[key] = fields[key](raw)
        except ValueError:
            raise EqrlError("--set", f"{pair!r}; expected a {fields[key].__name__} for {key}") from None
    return FinetuneConfig(**kw)


MAX_SEED = 29  # training env seeds TRAIN_SEED_BASE + 10,000·seed stay below the held-out eval seeds (1,000,000 up)


def check_config(cfg: FinetuneConfig, horizon: int) -> None:
    """Every knob checked before any rollout: one line naming the option."""
    if not 0 <= cfg.seed <= MAX_SEED:
        raise EqrlError("--seed", f"{cfg.seed}; expected 0 to {MAX_SEED} (the training episodes' env seeds "
                                  f"{TRAIN_SEED_BASE:,} + 10,000·seed stay below the held-out ones)")
    for name in ("noise_level", "sigma_min", "sigma_max", "clip", "kl", "lr", "noise_lr", "max_grad_norm"):
        if not math.isfinite(getattr(cfg, name)):
            raise EqrlError("--noise-level" if name == "noise_level" else "--set",
                            f"{name} = {getattr(cfg, name)}; expected a finite number")
    if cfg.method not in METHODS:
        raise EqrlError("--algorithm", f"{cfg.method!r}; expected one of {', '.join(METHODS)}")
    if cfg.k < (2 if cfg.method == "flow-sde" else 1):
        raise EqrlError("--base", f"K = {cfg.k}; expected K >= {2 if cfg.method == 'flow-sde' else 1}"
                                  + (" (flow-sde's one-step chain has no noise: σ_τ at τ = 1 is taken at 1 − Δ = 0)"
                                     if cfg.method == "flow-sde" else ""))
    if not 1 <= cfg.c <= horizon:
        raise EqrlError("--base", f"C = {cfg.c}; expected 1 <= C <= the sampler's horizon H = {horizon}")
    if not cfg.noise_level > 0 and cfg.method == "flow-sde":
        raise EqrlError("--noise-level", f"{cfg.noise_level}; expected a number > 0 (a = 0 is the deterministic ODE, "
                                         "which has no log-likelihood to fine-tune)")
    if cfg.noise_level < 0:
        raise EqrlError("--noise-level", f"{cfg.noise_level}; expected a number >= 0")
    if not 0 < cfg.sigma_min <= cfg.sigma_max:
        raise EqrlError("--set", f"sigma_min = {cfg.sigma_min}, sigma_max = {cfg.sigma_max}; expected "
                                 "0 < sigma_min <= sigma_max")
    for name in ("group", "groups", "epochs", "minibatch"):
        if getattr(cfg, name) < 1:
            raise EqrlError("--set", f"{name} = {getattr(cfg, name)}; expected an integer >= 1")
    if cfg.group < 2:
        raise EqrlError("--set", f"group = {cfg.group}; a group-relative advantage needs at least 2 episodes per seed")
    for name in ("clip", "lr", "noise_lr", "max_grad_norm"):
        if not getattr(cfg, name) > 0:
            raise EqrlError("--set", f"{name} = {getattr(cfg, name)}; expected a number > 0")
    if cfg.kl < 0:
        raise EqrlError("--set", f"kl = {cfg.kl}; expected a number >= 0")


@dataclass
class FinetuneSpec:
    task: str
    sampler_dir: str
    cfg: FinetuneConfig
    env_steps: int = 20_000
    eval_every: int = 5_000
    eval_episodes: int = 20
    max_steps: int = 500


def validate(spec: FinetuneSpec) -> None:
    for name, v in (("--env-steps", spec.env_steps), ("--eval-every", spec.eval_every),
                    ("--eval-episodes", spec.eval_episodes), ("--max-steps", spec.max_steps)):
        if v < 1:
            raise EqrlError(name, f"{v}; expected an integer >= 1")


@dataclass
class FinetuneRun:
    """Everything a run is; ``finetune/io.py`` saves and restores all of it, so ``--resume`` continues exactly."""

    policy: FlowPolicy
    opt: torch.optim.Optimizer
    rng: np.random.Generator
    meta: dict
    curve: list[dict] = field(default_factory=list)
    env_steps: int = 0
    episodes: int = 0
    collections: int = 0
    updates: int = 0
    next_eval: int = 0
    last_update: dict = field(default_factory=dict)


def make_policy(sampler, cfg: FinetuneConfig) -> FlowPolicy:
    """A trainable copy of the sampler's velocity net, its frozen start beside it."""
    net = copy.deepcopy(sampler.net)
    for p in net.parameters():
        p.requires_grad_(True)
    net.train()
    return FlowPolicy(sampler.cfg, net, copy.deepcopy(sampler.net).eval(), sampler.norm, cfg.method, cfg.k,
                      cfg.noise_level, cfg.sigma_min, cfg.sigma_max)


def make_optimizer(policy: FlowPolicy, cfg: FinetuneConfig) -> torch.optim.Optimizer:
    groups = [{"params": list(policy.net.parameters()), "lr": cfg.lr}]
    if policy.noise is not None:
        groups.append({"params": list(policy.noise.parameters()), "lr": cfg.noise_lr})
    return torch.optim.Adam(groups, fused=True)  # fused, as every optimizer here (numerics.py: the same bits on any CPU)


def batch_of(results: list, policy: FlowPolicy, group: int) -> Batch | None:
    """The executed chunks of a collection (queries with L > 0), each with its episode's group-relative advantage;
    None when no chunk was executed. Every chunk counts once, so a long episode weighs more than a short one."""
    adv = group_advantages(np.array([r.success for r in results]), group)
    obs, ws, a = [], [], []
    for r, ar in zip(results, adv, strict=True):
        for q in r.queries:
            if q["L"] > 0 and "u" in q:
                obs.append(r.steps[q["t"]]["obs"])
                ws.append(q["u"])
                a.append(ar)
    if not obs:
        return None
    shape = (-1, policy.k + 1, policy.cfg.horizon, policy.cfg.action_dim)
    obs_t = torch.as_tensor(np.stack(obs), dtype=torch.float32)
    return Batch(policy.obs_n(obs_t), torch.as_tensor(np.stack(ws), dtype=torch.float32).reshape(shape),
                 torch.as_tensor(np.array(a), dtype=torch.float32))


def evaluate_point(policy: FlowPolicy, cfg: FinetuneConfig, make_env: Callable, reset: Callable, episodes: list,
                   max_steps: int, fps: float) -> dict:
    """The deterministic ODE sampler of the weights as they stand at (K, C), w ~ N(0, I), on held-out seeds."""
    from eqrl_offline.eqrl.policy import FixedSchedule
    from eqrl_offline.sim.elastic_loop import plan_waves, run_episodes
    from eqrl_offline.sim.summary import summarize

    ode = policy.deterministic()
    with torch.random.fork_rng():
        res = run_episodes(make_env, reset, ode, FixedSchedule(cfg.k, cfg.c, "gaussian", ode, "finetune"),
                           plan_waves(episodes, 10), max_steps, log_steps=False)
    m = summarize(res, fps)
    return {"success": m["success"], "rel_nfe": m["rel_nfe"], "episodes": len(res)}


def finetune(spec: FinetuneSpec, on_point: Callable[[dict], None] | None = None,
             on_checkpoint: Callable[[FinetuneRun], None] | None = None,
             restore: Callable[[FinetuneRun], None] | None = None) -> FinetuneRun:
    """Fine-tune until ``env_steps``: a curve point (then ``on_checkpoint``) at env step 0 and every ``eval_every``."""
    from eqrl_offline.sampler.flow import load_flow_sampler
    from eqrl_offline.sim.collect import EnvPool
    from eqrl_offline.sim.elastic_loop import run_episodes
    from eqrl_offline.sim.evaluate import eval_seeds, sim_profile

    validate(spec)
    cfg = spec.cfg
    sampler = load_flow_sampler(spec.sampler_dir)
    check_config(cfg, sampler.horizon)
    profile = sim_profile("metaworld", spec.task)
    for what, mine, env in (("action", sampler.action_dim, profile.action_dim), ("state", sampler.obs_dim, profile.obs_dim)):
        if mine != env:
            raise EqrlError("--sampler", f"{spec.sampler_dir}: sampler {sampler.sampler_id} has {what} dim {mine}; "
                                         f"metaworld:{spec.task} needs {env}")
    torch.manual_seed(cfg.seed)
    policy = make_policy(sampler, cfg)
    run = FinetuneRun(policy, make_optimizer(policy, cfg), np.random.default_rng(cfg.seed),
                      {"source_id": sampler.sampler_id, "source": spec.sampler_dir})
    if restore is not None:
        restore(run)
    wave_size = cfg.group * cfg.groups
    pool = EnvPool(profile.make_env, max(wave_size, 10))
    make = pool.make
    held_out = eval_seeds(spec.eval_episodes, 0)
    stochastic = StochasticSampler(policy)
    sched = ChainSchedule(stochastic, cfg.c)

    def point() -> None:
        p = {"env_steps": run.env_steps, "episodes": run.episodes, "updates": run.updates,
             **evaluate_point(policy, cfg, make, profile.reset, held_out, spec.max_steps, profile.control_hz),
             **{k: run.last_update[k] for k in ("kl_ref", "clip_frac", "train_success") if k in run.last_update}}
        run.curve.append(p)
        if on_checkpoint is not None:  # published before it is shown: an interrupt from here on keeps this point
            on_checkpoint(run)
        if on_point is not None:
            on_point(p)

    try:
        if not run.curve:
            run.next_eval = spec.eval_every
            point()
        while run.env_steps < spec.env_steps:
            base = TRAIN_SEED_BASE + 10_000 * cfg.seed + run.collections * cfg.groups
            wave = [(run.episodes + i, base + i // cfg.group) for i in range(wave_size)]
            policy.eval()
            results = run_episodes(make, profile.reset, stochastic, sched, [wave], spec.max_steps,
                                   latent_seed=cfg.seed, log_steps=True)
            run.collections += 1
            run.episodes += len(results)
            run.env_steps += sum(r.length for r in results)
            policy.train()
            batch = batch_of(results, policy, cfg.group)
            stats = update(policy, run.opt, batch, cfg.epochs, cfg.minibatch, cfg.clip, cfg.kl, cfg.max_grad_norm,
                           run.rng) if batch is not None else {}
            run.updates += stats.get("minibatches", 0)
            run.last_update = {**stats, "train_success": float(np.mean([r.success for r in results]))}
            if run.env_steps >= run.next_eval or run.env_steps >= spec.env_steps:
                while run.next_eval <= run.env_steps:
                    run.next_eval += spec.eval_every
                point()
    finally:
        pool.close()
    return run
