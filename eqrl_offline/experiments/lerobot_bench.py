"""``make bench``'s comparison of our closed loop with LeRobot's own rollout, in LeRobot's envs: episodes/s side by side.

Both loops run the same policy in the same env from the same seeds, the same number of envs stepped together in one
process, one torch thread; LeRobot's side is ``eval_policy``, the rollout ``lerobot-eval`` runs (called without video
rendering). Rounds are interleaved and the median is reported.

* ``pusht``: the shipped ``lerobot-train`` DDIM policy (state-only: no rendering on either side), at its own (K, C) and
  at cheaper cells, which ``lerobot-eval`` cannot choose.
* ``aloha`` and ``metaworld``: image envs, where LeRobot renders every step and our loop renders only at query steps
  (``sim/lerobot_frames.py``). The policy is a DDIM DiffusionPolicy of random weights built by LeRobot for the env's
  own features (speed does not depend on the weights), and both loops cap episodes at the same lower step count.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np

from eqrl_offline.experiments.lerobot_agreement import lerobot, ours


def random_image_policy(task: str, out: Path, horizon: int, n_action_steps: int, resize: tuple[int, int]) -> Path:
    """A DDIM DiffusionPolicy for ``task``'s ``pixels_agent_pos`` features, random weights (seed 0), saved with its
    processors as ``lerobot-train`` saves one (unit statistics: the normalization is the identity's affine maps)."""
    import torch
    from lerobot.configs.types import FeatureType
    from lerobot.envs.utils import env_to_policy_features
    from lerobot.policies.diffusion.configuration_diffusion import DiffusionConfig
    from lerobot.policies.diffusion.modeling_diffusion import DiffusionPolicy
    from lerobot.policies.factory import make_pre_post_processors

    from eqrl_offline.sim.lerobot_env import env_config

    feats = env_to_policy_features(env_config(task, "pixels_agent_pos"))
    cfg = DiffusionConfig(noise_scheduler_type="DDIM", pretrained_backbone_weights=None, crop_shape=None,
                          resize_shape=resize, n_obs_steps=1, horizon=horizon, n_action_steps=n_action_steps,
                          down_dims=(32, 64, 128), num_train_timesteps=100, num_inference_steps=10, device="cpu",
                          push_to_hub=False)
    cfg.input_features = {k: f for k, f in feats.items() if f.type is not FeatureType.ACTION}
    cfg.output_features = {k: f for k, f in feats.items() if f.type is FeatureType.ACTION}
    torch.manual_seed(0)
    policy = DiffusionPolicy(cfg)
    stats = {}
    for k, f in feats.items():
        if f.type is FeatureType.VISUAL:
            stats[k] = {"mean": torch.full((3, 1, 1), 0.5), "std": torch.full((3, 1, 1), 0.25)}
        else:
            d = f.shape[0]
            stats[k] = {"min": -torch.ones(d), "max": torch.ones(d), "mean": torch.zeros(d), "std": torch.ones(d)}
    pre, post = make_pre_post_processors(cfg, dataset_stats=stats)
    policy.save_pretrained(out)
    pre.save_pretrained(out)
    post.save_pretrained(out)
    return out


def compare(policy: Path, task: str, episodes: int, envs: int, rounds: int, cheaper: tuple = (),
            max_steps: int | None = None) -> dict:
    """Episodes/s of both loops at the policy's own (K, C), interleaved rounds; then ours at ``cheaper`` cells."""
    os.environ.setdefault("TQDM_DISABLE", "1")
    probe = ours(policy, task, 1, 1, max_steps=max_steps or 10)  # warm-up, and the resolved observation type
    rates: dict[str, list[float]] = {"ours": [], "lerobot": []}
    for _ in range(rounds):
        rates["ours"].append(episodes / ours(policy, task, episodes, envs, max_steps=max_steps)["wall_s"])
        rates["lerobot"].append(episodes / lerobot(policy, task, probe["obs_type"], episodes, envs,
                                                   max_steps=max_steps)["wall_s"])
    med = {k: float(np.median(v)) for k, v in rates.items()}
    cells = {f"{k},{c}": episodes / ours(policy, task, episodes, envs, (k, c), max_steps=max_steps)["wall_s"]
             for k, c in cheaper}
    return {"task": task, "K0": probe["K"], "C0": probe["C"], "obs_type": probe["obs_type"], "episodes": episodes,
            "envs": envs, "max_steps": min(max_steps or probe["env_max_steps"], probe["env_max_steps"]), "rounds": rates, "median_episodes_per_s": med,
            "ratio": med["ours"] / med["lerobot"], "ours_at": cells,
            "ours_at_ratio": {k: v / med["lerobot"] for k, v in cells.items()}}


def bench(quick: bool) -> dict:
    """Every env of the comparison; the image envs only where their packages are installed."""
    import importlib.util

    n = 4 if quick else 20
    rows = [{**compare(Path("models/lerobot-pusht-ddim"), "pusht", n, min(n, 10), 1 if quick else 3,
                       cheaper=((5, 8), (2, 8), (1, 8))), "policy": "models/lerobot-pusht-ddim (lerobot-train)"}]
    images = [("aloha/AlohaTransferCube-v0", 64, 50, (48, 64), "gym_aloha"),
              ("metaworld/button-press-topdown-v3", 16, 8, (64, 64), "metaworld")]
    with tempfile.TemporaryDirectory() as tmp:
        for task, horizon, c0, resize, package in images:
            if importlib.util.find_spec(package) is None:
                continue
            policy = random_image_policy(task, Path(tmp) / task.replace("/", "-"), horizon, c0, resize)
            rows.append({**compare(policy, task, 2, 2, 1, cheaper=((5, c0),), max_steps=50 if quick else 100),
                         "policy": f"random weights, horizon {horizon}, frames resized to {resize[0]}x{resize[1]}"})
    return {"rows": rows, "threads": 1}
