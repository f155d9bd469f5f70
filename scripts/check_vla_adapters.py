"""The π0 / π0.5 adapters with real LeRobot policies (random weights, no hub access), on a GPU or on the CPU.

    python scripts/check_vla_adapters.py --out reports/vla-latency.json                 # a GPU: latency per step
    python scripts/check_vla_adapters.py --device cpu --score-only --policy pi0 \
        --score-store STORE --out reports/vla-cpu-check.json                             # the whole score path

It needs the 'vla' extra (``lerobot[pi,smolvla]``). It builds PI0Policy / PI05Policy at their real size, PaliGemma
gemma_2b with the gemma_300m action expert (4.0 B random parameters): LeRobot builds no smaller runnable π0, since
gemma_300m as the VLM fails at its first forward (the image projection is 2048 wide, the text 1024).

Without ``--score-only`` it checks that the same w gives the same chunk, a different w a different one, that K changes
the output, and times one query per denoising step at batch 1 (lerobot #1537: steps vs latency).

``--score-store STORE`` (a store of the v3.0 video fixture: ``eqrl ingest tests/fixtures/lerobot_v30_video``) runs the
whole score path with a policy whose inputs are that store's: ``observation.state`` (7) and ``observation.images.front``
(48x64 video frames, decoded by the store, padded to 224 by the policy itself), the frame's task string through
LeRobot's own pre-processor (``make_pre_post_processors``: normalization, newline, the tokenizer; π0.5 also tokenizes
the state), and ``eqrl_offline.proxy.score.score`` writing the table. It then checks, on two rows:
- the chunk ``eqrl`` generates for (o, w, K) equals LeRobot's own path: the dataset item as ``LeRobotDataset`` decodes
  it, the pre-processor, ``predict_action_chunk(noise=, num_steps=K)``, the post-processor;
- another task string, with the same state, frame and noise, gives another chunk.

The processors' tokenizer is PaliGemma's, from the hub. Where the hub cannot be reached (``HF_HUB_OFFLINE=1`` and no
cached copy), a byte-level BPE tokenizer made offline stands in for it under its hub name
(``eqrl_offline.sampler.vla_offline.hub_cache_tokenizer``), so LeRobot's pre-processor runs unchanged; the JSON says
which tokenizer ran.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

PALIGEMMA = "google/paligemma-3b-pt-224"


def use_offline_tokenizer_if_needed() -> str:
    """Before transformers is imported: the real tokenizer if it can be had, else an offline one under its name."""
    hub = Path(os.environ.get("HF_HUB_CACHE") or Path(os.environ.get("HF_HOME", Path.home() / ".cache/huggingface")) / "hub")
    if os.environ.get("HF_HUB_OFFLINE") != "1" or (hub / f"models--{PALIGEMMA.replace('/', '--')}").is_dir():
        return f"{PALIGEMMA} (the hub)"
    from eqrl_offline.sampler.vla_offline import hub_cache_tokenizer

    cache = Path(tempfile.mkdtemp(prefix="eqrl-hub-"))
    os.environ["HF_HUB_CACHE"] = str(cache)  # read once, when huggingface_hub is imported (next line)
    hub_cache_tokenizer(cache, PALIGEMMA, ["task 0", "task 1", "pick up the cube and place it", "State:", "Action:"])
    return f"byte-level BPE made offline, standing in for {PALIGEMMA}"


def pi_config(kind: str, device: str, feats: dict, action_dim: int):
    from lerobot.configs.types import FeatureType, PolicyFeature

    if kind == "pi05":
        from lerobot.policies.pi05.configuration_pi05 import PI05Config as Config
    else:
        from lerobot.policies.pi0.configuration_pi0 import PI0Config as Config
    return Config(paligemma_variant="gemma_2b", action_expert_variant="gemma_300m", device=device, input_features=feats,
                  output_features={"action": PolicyFeature(type=FeatureType.ACTION, shape=(action_dim,))})


def build_policy(kind: str, cfg):
    if kind == "pi05":
        from lerobot.policies.pi05.modeling_pi05 import PI05Policy as Policy
    else:
        from lerobot.policies.pi0.modeling_pi0 import PI0Policy as Policy
    return Policy(cfg).to(cfg.device)


def build_pi0(device: str, kind: str = "pi0"):
    from lerobot.configs.types import FeatureType, PolicyFeature

    feats = {"observation.state": PolicyFeature(type=FeatureType.STATE, shape=(8,)),
             "observation.images.base": PolicyFeature(type=FeatureType.VISUAL, shape=(3, 224, 224))}
    return build_policy(kind, pi_config(kind, device, feats, 7))


def score_path(store_dir: str, device: str, out: str, kind: str, tokenizer: str) -> dict:
    """π0 / π0.5 on a store's frames, state and task strings, through the library's score (the CLI's code after
    loading), and the chunk against LeRobot's own path."""
    from lerobot.configs.types import FeatureType, PolicyFeature
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.policies.factory import make_pre_post_processors

    from eqrl_offline.data.inputs import Inputs
    from eqrl_offline.data.store import Store
    from eqrl_offline.proxy.score import ScoreConfig, score
    from eqrl_offline.sampler.lerobot_adapters import LeRobotChunkSampler

    st = Store(Path(store_dir))
    feats = {"observation.state": PolicyFeature(type=FeatureType.STATE, shape=(st.state_dim,))}
    for key, shape in st.media.items():
        feats[key] = PolicyFeature(type=FeatureType.VISUAL, shape=tuple(shape["shape"]))
    torch.manual_seed(0)
    t0 = time.perf_counter()
    cfg = pi_config(kind, device, feats, st.action_dim)
    pol = build_policy(kind, cfg)
    build_s = time.perf_counter() - t0
    ds = LeRobotDataset("local/check", root=st.manifest["source"], video_backend="pyav")
    pre, post = make_pre_post_processors(cfg, dataset_stats=ds.meta.stats)  # as lerobot-train does (π0.5: quantiles)
    s = LeRobotChunkSampler(pol, device=device, preprocessor=pre, postprocessor=post, sampler_id=f"{kind}-random")
    assert s.input_spec.task and set(s.input_spec.images) == set(st.media), s.input_spec
    t0 = time.perf_counter()
    meta = score(st, s, Path(out), ScoreConfig(ks=[2, 5], cs=[10, 50], seeds=1, stride=6, batch=8))
    score_s = time.perf_counter() - t0

    rng = np.random.default_rng(0)
    equal, task_changes = [], []
    for row in (3, 15):
        w = rng.standard_normal((1, *s.latent_shape)).astype(np.float32)
        here = st.inputs(np.array([row]), s.input_spec)
        ours = s.sample(st.states()[[row]], w, 2, here)[0]
        item = ds[row]
        batch = pre({**{k: v for k, v in item.items() if k.startswith("observation.")}, "task": item["task"]})
        with torch.no_grad():
            theirs = post(pol.predict_action_chunk(batch, noise=s.full_noise(torch.as_tensor(w)).to(device), num_steps=2))
        equal.append(float(np.abs(ours - theirs[0].float().cpu().numpy()).max()))
        other = s.sample(st.states()[[row]], w, 2, Inputs(here.images, [f"{here.task[0]} elsewhere"]))[0]
        task_changes.append(float(np.abs(ours - other).max()))
    return {"policy": f"{kind} (PaliGemma gemma_2b + gemma_300m expert, random weights)",
            "parameters": sum(p.numel() for p in pol.parameters()), "tokenizer": tokenizer, "rows": meta["rows"],
            "chunks": meta["rows"] // 2,  # a row per (state, draw, K, C), two C "score_config": {"K": [2, 5], "C": [10, 50], "draws": 1, "stride": 6},
            "build_seconds": build_s, "score_seconds": score_s,
            "max_abs_diff_vs_lerobot_path": equal, "max_abs_change_with_another_task": task_changes,
            "images": {k: list(v["shape"]) for k, v in st.media.items()}}


def write_markdown(doc: dict, path: Path, command: str) -> None:
    lines = ["# π0 / π0.5 through the score path" + (" on the CPU" if doc["device"] == "cpu" else f" on {doc['device']}"), "",
             f"`{command}`", "", f"torch {torch.__version__}, device `{doc['device']}`. Random weights: these rows check",
             "that frames, task strings and LeRobot's processors reach the policy, not what a trained VLA does.", "",
             "| policy | parameters | tokenizer | chunks scored | build s | score s | max abs diff vs LeRobot's path "
             "| max abs change, another task string |", "|---|---|---|---|---|---|---|---|"]
    for r in doc["score_path"]:
        lines.append(f"| {r['policy']} | {r['parameters'] / 1e9:.2f} B | {r['tokenizer']} | {r['chunks']} "
                     f"| {r['build_seconds']:.0f} | {r['score_seconds']:.0f} "
                     f"| {', '.join(f'{d:.1e}' for d in r['max_abs_diff_vs_lerobot_path'])} "
                     f"| {', '.join(f'{d:.3f}' for d in r['max_abs_change_with_another_task'])} |")
    path.write_text("\n".join(lines) + "\n")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default="vla-latency.json")
    ap.add_argument("--device", default="cuda")
    ap.add_argument("--policy", default="pi0", help="pi0, pi05 or both (pi0,pi05) for the score path")
    ap.add_argument("--score-store", default=None, help="a store with camera frames (the v3.0 video fixture's)")
    ap.add_argument("--score-only", action="store_true", help="skip the latency checks")
    args = ap.parse_args()
    kinds = args.policy.split(",")
    if not set(kinds) <= {"pi0", "pi05"} or (args.score_only and not args.score_store):
        ap.error("--policy takes pi0 and/or pi05; --score-only needs --score-store")
    tokenizer = use_offline_tokenizer_if_needed()
    device = "cpu" if args.device == "cpu" else torch.cuda.get_device_name()
    doc = {"device": device, "torch": torch.__version__}
    if not args.score_only:
        doc.update(latency(args.device))
    if args.score_store:
        doc["score_path"] = []
        for kind in kinds:
            doc["score_path"].append(score_path(args.score_store, args.device,
                                                args.out.replace(".json", f"-{kind}-scores.parquet"), kind, tokenizer))
            print(json.dumps(doc["score_path"][-1], indent=2), flush=True)
    out = Path(args.out)
    out.write_text(json.dumps(doc, indent=2) + "\n")
    if args.score_store:
        import sys

        write_markdown(doc, out.with_suffix(".md"), "python " + " ".join(sys.argv))


def latency(device: str) -> dict:
    from eqrl_offline.sampler.lerobot_adapters import LeRobotChunkSampler

    torch.manual_seed(0)
    pol = build_pi0(device)
    tokens = torch.zeros(1, 16, dtype=torch.long, device=device)

    def extra(obs):
        b = obs.shape[0]
        return {"observation.images.base": torch.zeros(b, 3, 224, 224, device=device),
                "observation.language.tokens": tokens.expand(b, -1),
                "observation.language.attention_mask": torch.ones_like(tokens, dtype=torch.bool).expand(b, -1)}

    s = LeRobotChunkSampler(pol, extra_inputs=extra, device=device)
    obs = np.zeros((1, s.obs_dim), np.float32)
    w = np.random.default_rng(0).normal(size=(1, *s.latent_shape)).astype(np.float32)
    a, b = s.sample(obs, w, 5), s.sample(obs, w, 5)
    checks = {"same_w_same_chunk": bool(np.array_equal(a, b)),
              "other_w_other_chunk": bool(np.abs(a - s.sample(obs, -w, 5)).max() > 1e-4),
              "k_changes_output": bool(np.abs(a - s.sample(obs, w, 10)).max() > 1e-4)}
    sync = torch.cuda.synchronize if device != "cpu" else (lambda: None)
    lat = {}
    for k in (1, 2, 5, 10, 15):
        s.sample(obs, w, k)
        sync()
        t0 = time.perf_counter()
        for _ in range(5):
            s.sample(obs, w, k)
        sync()
        lat[k] = 1000 * (time.perf_counter() - t0) / 5
    del pol, s
    return {"latency_policy": "pi0 (PaliGemma gemma_2b + gemma_300m expert, random weights)", "checks": checks,
            "latency_ms_by_K": lat, "ms_per_step": (lat[15] - lat[1]) / 14}


if __name__ == "__main__":
    main()
