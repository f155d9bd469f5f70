"""GPU check of the π0 / SmolVLA adapters with real LeRobot policies (random weights, no hub access).

Run on a machine with a GPU and the 'pi' / 'smolvla' extras installed:
    python scripts/check_vla_adapters.py --out reports/vla-latency.json
It builds PI0Policy from its gemma_300m variants (1.8 B random parameters), wraps it as F(o, w, K), checks
that the same w gives the same chunk, a different w a different one, that K changes the output, and
measures the latency of one query per denoising step at batch 1 (lerobot #1537: steps vs latency).

``--score-store STORE`` (a store of the v3.0 video fixture, ``eqrl ingest tests/fixtures/lerobot_v30_video``) then runs
the whole score path with a π0 whose inputs are that store's: ``observation.state`` (7) and ``observation.images.front``
(48x64 video frames, decoded by the store and padded to 224 by π0 itself), the frame's task string through a
pre-processor, ``eqrl_offline.proxy.score.score`` writing the table. π0's own tokenizer step needs the PaliGemma
tokenizer from the hub; where it cannot load (offline machines) a stand-in step turns each task string into fixed
token ids, and the JSON says which one ran.
"""

from __future__ import annotations

import argparse
import json
import time
import zlib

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


def score_path(store_dir: str, device: str, out: str) -> dict:
    """π0 on a store's frames, state and task strings, through the library's score (the CLI's code after loading)."""
    from pathlib import Path

    from lerobot.configs.types import FeatureType, PolicyFeature
    from lerobot.policies.pi0.configuration_pi0 import PI0Config
    from lerobot.policies.pi0.modeling_pi0 import PI0Policy

    from eqrl_offline.data.store import Store
    from eqrl_offline.proxy.score import ScoreConfig, score
    from eqrl_offline.sampler.lerobot_adapters import LeRobotChunkSampler

    st = Store(Path(store_dir))
    feats = {"observation.state": PolicyFeature(type=FeatureType.STATE, shape=(st.state_dim,))}
    for key, shape in st.media.items():
        feats[key] = PolicyFeature(type=FeatureType.VISUAL, shape=tuple(shape["shape"]))
    cfg = PI0Config(paligemma_variant="gemma_300m", action_expert_variant="gemma_300m", device=device, input_features=feats,
                    output_features={"action": PolicyFeature(type=FeatureType.ACTION, shape=(st.action_dim,))})
    pol = PI0Policy(cfg).to(device)
    try:
        from lerobot.policies.factory import make_pre_post_processors

        pre, post = make_pre_post_processors(cfg, dataset_stats={k: {n: torch.tensor(v) for n, v in st.stats(k).items()}
                                                                 for k in ("observation.state", "action")})
        tokenizer = "lerobot (PaliGemma tokenizer)"
    except Exception as e:  # noqa: BLE001 - offline: the tokenizer cannot be fetched
        tokenizer = f"stand-in ({type(e).__name__})"
        post = None

        def pre(batch):
            b = dict(batch)
            texts = b.pop("task")
            ids = torch.tensor([[zlib.crc32(f'{t}:{i}'.encode()) % 1000 + 1 for i in range(16)] for t in texts], device=device)
            b["observation.language.tokens"] = ids
            b["observation.language.attention_mask"] = torch.ones_like(ids, dtype=torch.bool)
            return b
    s = LeRobotChunkSampler(pol, device=device, preprocessor=pre, postprocessor=post, sampler_id="pi0-random")
    assert s.input_spec.task and set(s.input_spec.images) == set(st.media), s.input_spec
    t0 = time.perf_counter()
    meta = score(st, s, Path(out), ScoreConfig(ks=[2, 5], cs=[10, 50], seeds=2, stride=6, batch=8))
    return {"tokenizer": tokenizer, "rows": meta["rows"], "nfe": meta["nfe"], "seconds": time.perf_counter() - t0,
            "images": {k: list(v["shape"]) for k, v in st.media.items()}}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default="vla-latency.json")
    ap.add_argument("--device", default="cuda")
    ap.add_argument("--score-store", default=None, help="a store with camera frames (the v3.0 video fixture's)")
    ap.add_argument("--score-only", action="store_true", help="skip the latency checks")
    args = ap.parse_args()
    if args.score_only:
        doc = {"score_path": score_path(args.score_store, args.device, args.out.replace(".json", "-scores.parquet"))}
        print(json.dumps(doc, indent=2))
        with open(args.out, "w") as f:
            json.dump(doc, f, indent=2)
        return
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
    if args.score_store:
        doc["score_path"] = score_path(args.score_store, args.device, args.out.replace(".json", "-scores.parquet"))
    print(json.dumps(doc, indent=2))
    with open(args.out, "w") as f:
        json.dump(doc, f, indent=2)


if __name__ == "__main__":
    main()
