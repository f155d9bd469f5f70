"""Does RL fine-tuning of the flow weights learn? (``eqrl report finetune``, the paper's NOISE and SDE rows.)

Per run (an ``eqrl finetune`` folder): the deterministic ODE eval's success at env step 0 and at the end, on the same
held-out episodes (eval seed 0), their difference, the success AUC over env steps and the stochastic chain's own
success in its last collection. Per method, over its training seeds (the unit of replication): the mean difference,
its range, how many seeds improved, and a one-sided sign-flip permutation p of the mean (exact over the 2^n flips; with
3 seeds it cannot go below 1/8, which the report says).
"""

from __future__ import annotations

import itertools
import json
from pathlib import Path

import numpy as np

from eqrl_offline.errors import EqrlError


def read_run(folder: Path) -> dict:
    """One finished run's curve document (``curve.json``); an unfinished or foreign folder is refused by name."""
    path = Path(folder) / "curve.json"
    if not path.is_file():
        raise EqrlError(folder, "has no curve.json; expected a finished 'eqrl finetune' folder")
    try:
        doc = json.loads(path.read_text())
        curve = doc["curve"]
        return {"run": str(folder), "method": doc["method"], "seed": int(doc["seed"]), "base": doc["base"],
                "task": doc["task"], "env_steps": int(doc["env_steps"]), "updates": int(doc["updates"]),
                "start": float(curve[0]["success"]), "final": float(curve[-1]["success"]),
                "episodes": int(curve[-1]["episodes"]), "auc": float(doc["auc"]),
                "train_success": curve[-1].get("train_success"), "kl_ref": curve[-1].get("kl_ref"),
                "curve": [{"env_steps": p["env_steps"], "success": p["success"]} for p in curve]}
    except (ValueError, KeyError, TypeError, IndexError) as e:
        raise EqrlError(path, f"not a fine-tuning curve ({type(e).__name__}: {e})") from None


def sign_flip_p(deltas: list[float]) -> float:
    """One-sided p of mean(Δ) > 0 under H0 (each seed's Δ as likely negated): the share of the 2^n sign flips whose
    mean is at least the observed one."""
    d = np.asarray(deltas, float)
    obs = d.mean()
    means = [float(np.mean(d * np.array(s))) for s in itertools.product((1.0, -1.0), repeat=len(d))]
    return float(np.mean([m >= obs - 1e-12 for m in means]))


def summarize_runs(runs: list[dict]) -> dict:
    """Per method: seeds, mean and range of final − start, seeds improved, sign-flip p, mean AUC."""
    out = {}
    for m in dict.fromkeys(r["method"] for r in runs):
        rs = sorted((r for r in runs if r["method"] == m), key=lambda r: r["seed"])
        d = [r["final"] - r["start"] for r in rs]
        out[m] = {"seeds": [r["seed"] for r in rs], "start": float(np.mean([r["start"] for r in rs])),
                  "final": float(np.mean([r["final"] for r in rs])), "delta_mean": float(np.mean(d)),
                  "delta_min": float(min(d)), "delta_max": float(max(d)), "improved": int(sum(x > 0 for x in d)),
                  "p_sign_flip": sign_flip_p(d), "p_floor": 1.0 / 2 ** len(d),
                  "auc": float(np.mean([r["auc"] for r in rs])), "env_steps": int(np.mean([r["env_steps"] for r in rs]))}
    return out
