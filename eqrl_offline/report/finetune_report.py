"""Writer of ``finetune-<name>.md/.json`` (``eqrl report finetune``): the fine-tuning runs and their per-method summary
from ``analysis/finetune.py``."""

from __future__ import annotations

from pathlib import Path

from eqrl_offline.fsutil import write_json_atomic, write_text_atomic

DIFFERS = [
    "## Names, and what differs from the paper's rows",
    "",
    "The paper (§4, Baselines) calls RLinf-Noise its Flow-GRPO row and RLinf-SDE its ReinFlow row; by mechanism the "
    "pairing is the other way round, and the methods here are named by mechanism: `flow-noise` is ReinFlow's learned "
    "exploration noise (the paper's SDE row), `flow-sde` is Flow-GRPO's ODE-to-SDE conversion (the paper's NOISE row).",
    "",
    "| | the paper (RLinf, πRL) | here |",
    "|---|---|---|",
    "| policy | π0 / π0.5 (a VLM and an action expert) | the built-in flow-matching MLP, every weight fine-tuned |",
    "| advantage | PPO with GAE and a value head, or GRPO (RLinf offers both; the paper does not say which) | "
    "group-relative (GRPO's): 8 episodes per env seed, no value head (sparse success, few CPU episodes) |",
    "| ratio | not stated | per denoising step (DPPO's two-level MDP), clipped at ε = 0.1, β = 0.01 KL to the start |",
    "| flow-sde noise level a | not stated (RLinf's default: 0.5) | 0.1: at 0.5 the start's stochastic chain succeeded "
    "on 1 of 32 episodes here (5 of 32 at 0.1; its ODE 10 of 30) |",
    "| flow-noise σ | learned, bounded | σ_φ(o, τ) ∈ [0.08, 0.16] in normalized action units (ReinFlow's state tasks) |",
    "| evaluation | deterministic | the deterministic ODE of the fine-tuned weights at the same cell |",
    "| env steps | 5·10⁵ (the paper's online budget) | 3·10⁴ per run on 2 CPU cores |",
]


def write_finetune_report(out_dir: Path, name: str, runs: list[dict], methods: dict) -> Path:
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    first = runs[0]
    lines = [f"# RL fine-tuning of the flow weights: {first['task']} at (K, C) = ({first['base'][0]}, {first['base'][1]})",
             "",
             "`eqrl finetune` (the paper's NOISE and SDE baselines): PPO on the sampler's own weights, per-denoising-step "
             "ratios, group-relative advantages on the env's success, a KL to the starting weights. Success is the "
             "deterministic ODE sampler's, at the same cell, on the same held-out episodes (eval seed 0) at env step 0 "
             "and at the end; the unit of replication is the training seed.",
             "",
             "| method | seeds | start | final | Δ mean [min, max] | seeds improved | sign-flip p (floor) | AUC | env steps |",
             "|---|---|---|---|---|---|---|---|---|"]
    for m, s in methods.items():
        lines.append(f"| {m} | {len(s['seeds'])} | {s['start']:.2f} | {s['final']:.2f} | {s['delta_mean']:+.2f} "
                     f"[{s['delta_min']:+.2f}, {s['delta_max']:+.2f}] | {s['improved']} of {len(s['seeds'])} | "
                     f"{s['p_sign_flip']:.3f} ({s['p_floor']:.3f}) | {s['auc']:.3f} | {s['env_steps']} |")
    lines += ["", "Per run (train success: the stochastic chain's own success in its last collection):", "",
              "| method | seed | start | final | Δ | AUC | train success | KL to start (per step) | updates | episodes per eval |",
              "|---|---|---|---|---|---|---|---|---|---|"]
    for r in sorted(runs, key=lambda r: (r["method"], r["seed"])):
        ts = f"{r['train_success']:.2f}" if r["train_success"] is not None else "-"
        kl = f"{r['kl_ref']:.2f}" if r["kl_ref"] is not None else "-"
        lines.append(f"| {r['method']} | {r['seed']} | {r['start']:.2f} | {r['final']:.2f} | {r['final'] - r['start']:+.2f} "
                     f"| {r['auc']:.3f} | {ts} | {kl} | {r['updates']} | {r['episodes']} |")
    lines += ["", *DIFFERS]
    path = out_dir / f"{name}.md"
    write_text_atomic(path, "\n".join(lines) + "\n")
    write_json_atomic(out_dir / f"{name}.json", {"runs": runs, "methods": methods})
    return path
