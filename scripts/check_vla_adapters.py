"""GPU check of the π0 / SmolVLA adapters with real LeRobot policies (random weights, no hub access).

Run on a machine with a GPU and the 'pi' / 'smolvla' extras installed:
    python scripts/check_vla_adapters.py --out reports/vla-latency.json
It builds PI0Policy from its gemma_300m variants (1.8 B random parameters), wraps it as F(o, w, K), checks
that the same w gives the same chunk, a different w a different one, that K changes the output, and
measures the latency of one query per denoising step at batch 1 (lerobot #1537: steps vs latency).
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch


def build_pi0(device: str):
    from lerobot.configs.types import FeatureType, PolicyFeature
    from lerobot.policies.pi0.configuration_pi0 import PI0Config
    from lerobot.policies.pi0.modeling_pi0 import PI0Policy

    cfg = PI0Config(paligemma_variant="gemma_300m", action_expert_variant="gemma_300m", device=device,
                    input_features={"observation.state": PolicyFeature(type=FeatureType.STATE, shape=(8,)),
                                    "observation.images.base": PolicyFeature(type=FeatureType.VISUAL, shape=(3, 224, 224))},
                    output_features={"action": PolicyFeature(type=FeatureType.ACTION, shape=(7,))})
    return PI0Policy(cfg).to(device)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default="vla-latency.json")
    ap.add_argument("--device", default="cuda")
    args = ap.parse_args()
    from eqrl_offline.sampler.lerobot_adapters import LeRobotChunkSampler

    torch.manual_seed(0)
    pol = build_pi0(args.device)
    tokens = torch.zeros(1, 16, dtype=torch.long, device=args.device)

    def extra(obs):
        b = obs.shape[0]
        return {"observation.images.base": torch.zeros(b, 3, 224, 224, device=args.device),
                "observation.language.tokens": tokens.expand(b, -1),
                "observation.language.attention_mask": torch.ones_like(tokens, dtype=torch.bool).expand(b, -1)}

    s = LeRobotChunkSampler(pol, extra_inputs=extra, device=args.device)
    obs = np.zeros((1, s.obs_dim), np.float32)
    w = np.random.default_rng(0).normal(size=(1, *s.latent_shape)).astype(np.float32)
    a, b = s.sample(obs, w, 5), s.sample(obs, w, 5)
    checks = {"same_w_same_chunk": bool(np.array_equal(a, b)),
              "other_w_other_chunk": bool(np.abs(a - s.sample(obs, -w, 5)).max() > 1e-4),
              "k_changes_output": bool(np.abs(a - s.sample(obs, w, 10)).max() > 1e-4)}
    lat = {}
    for k in (1, 2, 5, 10, 15):
        s.sample(obs, w, k)
        torch.cuda.synchronize()
        t0 = time.perf_counter()
        for _ in range(5):
            s.sample(obs, w, k)
        torch.cuda.synchronize()
        lat[k] = 1000 * (time.perf_counter() - t0) / 5
    doc = {"policy": "pi0 (gemma_300m x2, random weights)", "device": torch.cuda.get_device_name(), "checks": checks,
           "latency_ms_by_K": lat, "ms_per_step": (lat[15] - lat[1]) / 14}
    print(json.dumps(doc, indent=2))
    with open(args.out, "w") as f:
        json.dump(doc, f, indent=2)


if __name__ == "__main__":
    main()
