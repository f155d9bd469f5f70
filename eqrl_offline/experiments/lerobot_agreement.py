"""Our closed loop against LeRobot's own, in one of LeRobot's simulators, for a policy trained with ``lerobot-train``.

Three checks, each on the same env seeds (eval's held-out seeds, 1,000,000 upward):

1. **Success.** ``eqrl eval``'s ``--method base`` (the policy's own (K, C) = (``num_inference_steps``,
   ``n_action_steps``), w ~ N(0, I): the policy's own sampling) against LeRobot's ``eval_policy``, the rollout
   ``lerobot-eval`` runs, on N episodes each: success with Wilson 95 % intervals, and the episode's best reward
   (PushT: its coverage of the goal), whose mean is compared by a Welch t-test. ``eval_policy`` is called in this
   process with ``max_episodes_rendered=0``: ``lerobot-eval``'s CLI renders a video of its first 10 episodes and has
   no flag to turn that off.
2. **The first chunk.** From each of the first seeds' reset, with the same noise w (a seeded ``torch.randn``):
   LeRobot's path (``preprocess_observation`` → env pre-processor → the policy's pre-processor → ``select_action(...,
   noise=w)`` → post-processor, the first action and the queue behind it) and ours (``LeRobotSimEnv`` →
   ``sampler.sample(row, w, K0)``) give the same chunk; the largest absolute difference is reported.
3. **Speed.** Episodes/s of both loops at the same number of envs stepped together, one torch thread, side by side
   (``make bench`` measures it more carefully: ``experiments/lerobot_bench.py``).

    python -m eqrl_offline.experiments.lerobot_agreement --policy DIR --env pusht --episodes 50
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from eqrl_offline.errors import EqrlError
from eqrl_offline.fsutil import write_json_atomic, write_text_atomic
from eqrl_offline.sim.metaworld_env import EVAL_SEED_BASE
from eqrl_offline.stats import welch_p, wilson_interval


class _BestReward:
    """A :class:`LeRobotSimEnv` that keeps each episode's best reward, by env seed."""

    def __init__(self, env, best: dict):
        self.env, self.best, self.seed = env, best, None

    def reset(self, seed: int) -> np.ndarray:
        self.seed = int(seed)
        self.best[self.seed] = 0.0
        return self.env.reset(seed)

    def step(self, action):
        out = self.env.step(action)
        self.best[self.seed] = max(self.best[self.seed], out[1])
        return out

    def policy_inputs(self):
        return self.env.policy_inputs()

    def want_frames(self, needed: bool) -> None:
        self.env.want_frames(needed)

    def close(self) -> None:
        self.env.close()


def ours(policy: Path, task: str, episodes: int, envs: int, cell: tuple[int, int] | None = None,
         max_steps: int | None = None) -> dict:
    """``eqrl eval``'s loop at the policy's own (K, C) (or ``cell``), one process, ``envs`` envs stepped together."""
    import torch

    from eqrl_offline.sampler import load_sampler
    from eqrl_offline.sim.elastic_loop import plan_waves, run_episodes
    from eqrl_offline.sim.evaluate import eval_seeds
    from eqrl_offline.sim.lerobot_env import LeRobotSimEnv, resolve
    from eqrl_offline.sim.methods import MethodSpec, build_scheduler

    torch.set_num_threads(1)
    sampler = load_sampler(str(policy))
    setup = resolve(task, sampler.obs_parts, sampler.input_spec, sampler.obs_dim, sampler.action_dim)
    k0, c0 = cell or sampler.native_cell
    sched = build_scheduler(MethodSpec("base", k0, c0), sampler)
    best: dict[int, float] = {}
    probe = LeRobotSimEnv(setup)
    env_cap = probe.max_steps
    cap = min(env_cap, max_steps or env_cap)
    probe.close()
    built = [LeRobotSimEnv(setup, lazy=True) for _ in range(min(envs, episodes))]  # built before the clock, as LeRobot's
    t0 = time.perf_counter()
    res = run_episodes(lambda: _BestReward(built.pop(), best), lambda e, s: e.reset(s), sampler, sched,
                       plan_waves(eval_seeds(episodes), envs), cap, log_steps=False)
    wall = time.perf_counter() - t0
    return {"seeds": [r.seed for r in res], "success": [bool(r.success) for r in res],
            "max_reward": [float(best[r.seed]) for r in res], "wall_s": wall, "K": k0, "C": c0,
            "obs_type": setup.obs_type, "max_steps": cap, "env_max_steps": env_cap}


def _lerobot_parts(policy: Path, task: str, obs_type: str):
    """What ``lerobot-eval``'s ``eval_main`` builds: the env config, the policy, its processors, the env's."""
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.envs.factory import make_env_pre_post_processors
    from lerobot.policies.factory import make_policy, make_pre_post_processors

    from eqrl_offline.sampler.policy_folder import check_policy_folder, hub_offline
    from eqrl_offline.sim.lerobot_env import env_config

    check_policy_folder(policy, with_processors=True)  # a folder is data: no step of it may name code
    env_cfg = env_config(task, obs_type)
    with hub_offline():
        cfg = PreTrainedConfig.from_pretrained(policy, local_files_only=True)
        cfg.pretrained_path, cfg.device = str(policy), "cpu"
        pol = make_policy(cfg=cfg, env_cfg=env_cfg)
    pol.eval()
    pre, post = make_pre_post_processors(policy_cfg=cfg, pretrained_path=str(policy),
                                         preprocessor_overrides={"device_processor": {"device": "cpu"},
                                                                 "rename_observations_processor": {"rename_map": {}}})
    env_pre, env_post = make_env_pre_post_processors(env_cfg=env_cfg, policy_cfg=cfg)
    return env_cfg, pol, pre, post, env_pre, env_post


def lerobot(policy: Path, task: str, obs_type: str, episodes: int, envs: int, seed: int = 0,
            max_steps: int | None = None) -> dict:
    """LeRobot's ``eval_policy`` (``lerobot-eval``'s rollout) on the same seeds, ``envs`` envs in one vector env;
    ``max_steps`` lowers the episode cap its rollout reads (each env's ``_max_episode_steps``)."""
    import torch
    from lerobot.envs.factory import make_env
    from lerobot.scripts.lerobot_eval import eval_policy
    from lerobot.utils.random_utils import set_seed

    torch.set_num_threads(1)
    env_cfg, pol, pre, post, env_pre, env_post = _lerobot_parts(policy, task, obs_type)
    vec = next(iter(next(iter(make_env(env_cfg, n_envs=envs, use_async_envs=False).values())).values()))
    if max_steps is not None:
        for e in vec.envs:  # the first wrapper that has it (a TimeLimit), else the env itself
            e.set_wrapper_attr("_max_episode_steps", min(int(e.get_wrapper_attr("_max_episode_steps")), max_steps))
    set_seed(seed)
    t0 = time.perf_counter()
    try:
        with torch.no_grad():
            info = eval_policy(vec, pol, env_pre, env_post, pre, post, n_episodes=episodes, max_episodes_rendered=0,
                               start_seed=EVAL_SEED_BASE)
    finally:
        vec.close()
    wall = time.perf_counter() - t0
    per = info["per_episode"]
    return {"seeds": [int(p["seed"]) for p in per], "success": [bool(p["success"]) for p in per],
            "max_reward": [float(p["max_reward"]) for p in per], "wall_s": wall}


def first_chunks(policy: Path, task: str, obs_type: str, seeds: list[int]) -> list[float]:
    """Max |chunk_ours − chunk_lerobot| of the first query from each seed's reset, under the same noise."""
    import torch
    from lerobot.envs.factory import make_env
    from lerobot.envs.utils import NEW_ROLLOUT_OPTION, preprocess_observation

    from eqrl_offline.sampler import load_sampler
    from eqrl_offline.sim.lerobot_env import LeRobotSimEnv, resolve

    env_cfg, pol, pre, post, env_pre, _ = _lerobot_parts(policy, task, obs_type)
    sampler = load_sampler(str(policy))
    setup = resolve(task, sampler.obs_parts, sampler.input_spec, sampler.obs_dim, sampler.action_dim)
    k0, _ = sampler.native_cell
    mine = LeRobotSimEnv(setup)
    vec = next(iter(next(iter(make_env(env_cfg, n_envs=1, use_async_envs=False).values())).values()))
    diffs = []
    try:
        for s in seeds:
            g = torch.Generator().manual_seed(s)
            noise = torch.randn((1, *sampler.latent_shape), generator=g)
            raw, _ = vec.reset(seed=[s], options={NEW_ROLLOUT_OPTION: True})
            obs = preprocess_observation(raw)
            try:  # lerobot-eval's reading of the task string
                obs["task"] = list(vec.call("task_description"))
            except (AttributeError, NotImplementedError):
                try:
                    obs["task"] = list(vec.call("task"))
                except (AttributeError, NotImplementedError):
                    obs["task"] = [""]
            batch = pre(env_pre(obs))
            pol.reset()
            with torch.no_grad():
                first = pol.select_action(batch, noise=noise.clone())
                theirs = torch.stack([first, *list(pol._queues["action"])], dim=1)
            theirs = post(theirs).numpy()[0]
            row = mine.reset(s)
            inputs = mine.policy_inputs() if not sampler.input_spec.empty else None
            chunk = sampler.sample(row[None].astype(np.float32), noise.numpy(), k0, inputs)[0]
            diffs.append(float(np.abs(chunk - theirs).max()))
    finally:
        vec.close()
        mine.close()
    return diffs


def summarize(side: dict) -> dict:
    n, k = len(side["success"]), int(sum(side["success"]))
    r = np.asarray(side["max_reward"])
    half = 1.96 * r.std(ddof=1) / np.sqrt(n) if n > 1 else float("nan")
    return {"episodes": n, "successes": k, "success": k / n, "ci": list(wilson_interval(k, n)),
            "max_reward_mean": float(r.mean()), "max_reward_ci": [float(r.mean() - half), float(r.mean() + half)],
            "episodes_per_s": n / side["wall_s"], "wall_s": side["wall_s"]}


def render(doc: dict) -> str:
    o, t = doc["ours"], doc["lerobot"]
    row = "| {} | {}/{} = {:.2f} [{:.2f}, {:.2f}] | {:.3f} [{:.3f}, {:.3f}] | {:.2f} |"
    lines = [f"# `eqrl eval --sim lerobot:{doc['task']}` against LeRobot's own rollout", "",
             f"Policy: `{doc['policy']}` ({doc['policy_note']}). Env: LeRobot's `{doc['task']}` "
             f"(obs_type `{doc['obs_type']}`, episode cap {doc['max_steps']}), seeds {doc['seeds'][0]}–{doc['seeds'][1]}, "
             f"{doc['envs']} envs stepped together, one torch thread. Both loops at the policy's own "
             f"(K, C) = ({doc['K']}, {doc['C']}) with fresh Gaussian noise per query.", "",
             "| loop | success [95 % Wilson] | mean best reward [95 %] | episodes/s |", "|---|---|---|---|",
             row.format("`eqrl eval --method base`", o["successes"], o["episodes"], o["success"], *o["ci"],
                        o["max_reward_mean"], *o["max_reward_ci"], o["episodes_per_s"]),
             row.format("LeRobot `eval_policy` (`lerobot-eval`'s rollout)", t["successes"], t["episodes"], t["success"],
                        *t["ci"], t["max_reward_mean"], *t["max_reward_ci"], t["episodes_per_s"]), "",
             f"- Success intervals overlap: **{doc['success_intervals_overlap']}**; best reward, Welch t-test "
             f"p = {doc['max_reward_p']:.2f} ({'no difference detected' if doc['max_reward_p'] >= 0.05 else 'they differ'}).",
             f"- First chunk under the same noise, {len(doc['first_chunk_max_abs_diff'])} seeds: largest |difference| "
             f"{max(doc['first_chunk_max_abs_diff']):.2e} (action units; tolerance 1e-5: "
             f"**{'identical' if doc['first_chunk_identical'] else 'NOT identical'}**).",
             f"- Speed: ours {o['episodes_per_s']:.2f} episodes/s, LeRobot's {t['episodes_per_s']:.2f} "
             f"({o['episodes_per_s'] / t['episodes_per_s']:.2f}×), same machine, one run.", "",
             doc["caveat"], ""]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--policy", type=Path, required=True, help="a lerobot-train pretrained_model folder")
    ap.add_argument("--env", default="pusht", help="LeRobot env: <env_type>[/<task>]")
    ap.add_argument("--episodes", type=int, default=50)
    ap.add_argument("--envs", type=int, default=10)
    ap.add_argument("--chunk-seeds", type=int, default=5)
    ap.add_argument("--note", default="", help="how the policy was trained (for the report)")
    ap.add_argument("--max-steps", type=int, default=None, help="a lower episode cap, the same for both loops")
    ap.add_argument("--out", type=Path, default=Path("reports/lerobot-eval-agreement"))
    a = ap.parse_args(argv)
    if a.episodes < 2 or a.envs < 1 or a.chunk_seeds < 1 or (a.max_steps is not None and a.max_steps < 1):
        raise SystemExit("--episodes must be >= 2, --envs, --chunk-seeds and --max-steps >= 1")
    if not (a.policy / "config.json").is_file():
        raise SystemExit(f"{a.policy}: not a policy folder (config.json is missing)")
    try:
        mine = ours(a.policy, a.env, a.episodes, a.envs, max_steps=a.max_steps)
        theirs = lerobot(a.policy, a.env, mine["obs_type"], a.episodes, a.envs, max_steps=a.max_steps)
        diffs = first_chunks(a.policy, a.env, mine["obs_type"], [EVAL_SEED_BASE + i for i in range(a.chunk_seeds)])
    except EqrlError as e:
        raise SystemExit(str(e)) from None
    if mine["seeds"] != theirs["seeds"]:
        raise SystemExit(f"the two loops ran other seeds: {mine['seeds'][:3]}... vs {theirs['seeds'][:3]}...")
    o, t = summarize(mine), summarize(theirs)
    doc = {"task": a.env, "policy": str(a.policy), "policy_note": a.note, "obs_type": mine["obs_type"],
           "max_steps": mine["max_steps"], "K": mine["K"], "C": mine["C"], "envs": a.envs,
           "seeds": [mine["seeds"][0], mine["seeds"][-1]], "ours": o, "lerobot": t,
           "per_episode": {"seed": mine["seeds"], "ours_success": mine["success"], "lerobot_success": theirs["success"],
                           "ours_max_reward": mine["max_reward"], "lerobot_max_reward": theirs["max_reward"]},
           "success_intervals_overlap": bool(o["ci"][0] <= t["ci"][1] and t["ci"][0] <= o["ci"][1]),
           "max_reward_p": welch_p(mine["max_reward"], theirs["max_reward"]),
           "first_chunk_max_abs_diff": diffs, "first_chunk_identical": bool(max(diffs) <= 1e-5),
           "speed_ratio": o["episodes_per_s"] / t["episodes_per_s"],
           "caveat": ("Both loops draw their noise independently (ours from numpy's generator seeded by the episode, "
                      "LeRobot's from torch's global one), so episodes agree in distribution, not one by one; the "
                      "first-chunk check is the one where the noise is shared.")}
    a.out.parent.mkdir(parents=True, exist_ok=True)
    write_json_atomic(a.out.with_suffix(".json"), doc)
    write_text_atomic(a.out.with_suffix(".md"), render(doc))
    print(render(doc))
    return doc


if __name__ == "__main__":
    main()
