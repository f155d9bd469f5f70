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
    import sys

    assert "huggingface_hub" not in sys.modules, "HF_HUB_CACHE must be set before huggingface_hub is imported"
    hub = Path(os.environ.get("HF_HUB_CACHE") or Path(os.environ.get("HF_HOME", Path.home() / ".cache/huggingface")) / "hub")
    offline = os.environ.get("HF_HUB_OFFLINE", "").upper() in ("1", "ON", "YES", "TRUE")
    snapshots = hub / f"models--{PALIGEMMA.replace('/', '--')}" / "snapshots"
    if not offline or any(snapshots.glob("*/tokenizer*")):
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
    cfg_score = ScoreConfig(ks=[2, 5], cs=[10, 50], seeds=1, stride=6, batch=8)
    t0 = time.perf_counter()
    meta = score(st, s, Path(out), cfg_score)
    score_s = time.perf_counter() - t0

    # LeRobot's own path: the dataset item as LeRobotDataset decodes it, the pre-processor, predict_action_chunk (π0's
    # select_action takes neither noise nor num_steps) with the noise tiled here, not by the adapter, the post-processor
    rng = np.random.default_rng(0)
    batch_diff, chunk_diff, task_change = [], [], []
    for row in (3, 15):
        w = rng.standard_normal((1, *s.latent_shape)).astype(np.float32)
        noise = torch.as_tensor(w)[:, None].expand(1, cfg.chunk_size, cfg.max_action_dim).contiguous().to(device)
        here = st.inputs(np.array([row]), s.input_spec)
        item = ds[row]
        batch = pre({**{k: v for k, v in item.items() if k.startswith("observation.")}, "task": item["task"]})
        ours_batch = s._batch(torch.as_tensor(st.states()[[row]], device=s.device), here)
        assert set(ours_batch) == {k for k in batch if k.startswith("observation.")}, (sorted(ours_batch), sorted(batch))
        batch_diff.append(max(float((ours_batch[k].float() - batch[k].float()).abs().max()) for k in ours_batch))
        for k in (2, 5):
            ours = s.sample(st.states()[[row]], w, k, here)[0]
            with torch.no_grad():
                theirs = post(pol.predict_action_chunk(batch, noise=noise, num_steps=k))[0].float().cpu().numpy()
            chunk_diff.append(float(np.abs(ours - theirs).max()))
        other = s.sample(st.states()[[row]], w, 5, Inputs(here.images, [f"{here.task[0]} elsewhere"]))[0]
        task_change.append(float(np.abs(ours - other).max()))
    checks = {"inputs_equal": max(batch_diff) == 0.0, "chunks_equal": max(chunk_diff) <= 1e-5,
              "task_reaches_policy": min(task_change) > 1e-4}
    return {"policy": f"{kind} (PaliGemma gemma_2b + gemma_300m expert, random weights)",
            "parameters": sum(p.numel() for p in pol.parameters()), "tokenizer": tokenizer, "rows": meta["rows"],
            "chunks": meta["rows"] // len(cfg_score.cs),  # a row per (state, draw, K, C)
            "score_config": {"K": cfg_score.ks, "C": cfg_score.cs, "draws": cfg_score.seeds, "stride": cfg_score.stride},
            "build_seconds": build_s, "score_seconds": score_s, "checked_rows": [3, 15], "checked_K": [2, 5],
            "max_abs_diff_inputs": batch_diff, "max_abs_diff_vs_lerobot_path": chunk_diff,
            "max_abs_change_with_another_task": task_change, "checks": checks,
            "images": {k: list(v["shape"]) for k, v in st.media.items()}}


def write_markdown(doc: dict, path: Path, command: str) -> None:
    where = "the CPU" if doc["device"] == "cpu" else doc["device"]
    lines = [f"# π0 / π0.5 through the score path on {where}", "", f"`{command}`", "",
             f"Host: {doc['host_cpu']}; torch {doc['torch']}; oneMKL branch {doc['numerics']['mkl_cbwr']}; peak memory "
             f"{doc['peak_rss_gb']:.1f} GB. Random weights: these rows check that frames, task strings and LeRobot's "
             "processors reach the policy, not what a trained VLA does.", "",
             "| policy | parameters | tokenizer | chunks scored | build s | score s | inputs vs LeRobot's | chunks vs "
             "LeRobot's path | change, another task string | checks |", "|---|---|---|---|---|---|---|---|---|---|"]
    for r in doc["score_path"]:
        lines.append(f"| {r['policy']} | {r['parameters'] / 1e9:.2f} B | {r['tokenizer']} | {r['chunks']} "
                     f"| {r['build_seconds']:.0f} | {r['score_seconds']:.0f} | {max(r['max_abs_diff_inputs']):.1e} "
                     f"| {max(r['max_abs_diff_vs_lerobot_path']):.1e} "
                     f"| {min(r['max_abs_change_with_another_task']):.3f} | {'pass' if all(r['checks'].values()) else 'FAIL'} |")
    cfg = doc["score_path"][0]["score_config"] if doc["score_path"] else {}
    lines += ["", f"Each policy scores the store's states every {cfg.get('stride')} frames at K ∈ {cfg.get('K')}, "
              f"{cfg.get('draws')} draw, C ∈ {cfg.get('C')}, with its camera frames and task strings through LeRobot's "
              "own pre-processor (π0.5's also writes the discretized state into the prompt).",
              "", "*Inputs vs LeRobot's*: on rows 3 and 15, the largest difference between the batch `eqrl` builds from "
              "the store (frames, state, task string, through the pre-processor) and the dataset item as "
              "`LeRobotDataset` decodes it through the same pre-processor. *Chunks vs LeRobot's path*: at K ∈ {2, 5}, "
              "`eqrl`'s chunk against `predict_action_chunk(noise=, num_steps=K)` on that item, the noise tiled "
              "independently of the adapter, then the post-processor; it is the same model call (π0's `select_action` "
              "takes neither noise nor K), so this checks the inputs, the noise layout and the units. *Change, another "
              "task string*: the smallest change of the chunk when only the task string differs: the string reaches "
              "the model.", "",
              "The seconds say what a CPU check costs on this 2-core machine; they are not benchmarks."]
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
    import resource
    import sys

    from eqrl_offline.numerics import host_cpu, numerics

    device = "cpu" if args.device == "cpu" else torch.cuda.get_device_name(torch.device(args.device))
    doc = {"device": device, "host_cpu": host_cpu(), "torch": torch.__version__, "numerics": numerics()}
    if not args.score_only:
        doc.update(latency(args.device))
    out = Path(args.out)
    if args.score_store:
        doc["score_path"] = []
        for kind in kinds:
            doc["score_path"].append(score_path(args.score_store, args.device,
                                                str(out.with_name(f"{out.stem}-{kind}-scores.parquet")), kind, tokenizer))
            print(json.dumps(doc["score_path"][-1], indent=2), flush=True)
    doc["peak_rss_gb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20
    out.write_text(json.dumps(doc, indent=2) + "\n")
    if args.score_store:
        write_markdown(doc, out.with_suffix(".md"), "python " + " ".join(sys.argv))
    failed = [f"{r['policy']}: {k}" for r in doc.get("score_path", []) for k, ok in r["checks"].items() if not ok]
    failed += [k for k, ok in doc.get("checks", {}).items() if not ok]
    if failed:
        sys.exit("failed: " + "; ".join(failed))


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
