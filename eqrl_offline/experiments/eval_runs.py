"""The runs every experiment driver dispatches: ``eqrl`` CLI commands (``eqrl_cmd``), ``eqrl eval`` jobs run once and
reused while their log still matches (``evaluate_all``), and one seed's row of a table (``seed_row``).

An eval job is ``(task, sampler, methods, episodes, seed, out)``, ``methods`` an eval ``--method`` name -> value (a
folder, or None). A log in ``out`` is reused only when it ran exactly those methods, episodes and seed, on the
adaptors and step classifiers as they are now (their weights' digests, recorded in the log).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from eqrl_offline.eqrl.policy_io import adaptor_digest
from eqrl_offline.eqrl.step_classifier import WEIGHTS as CLASSIFIER_WEIGHTS
from eqrl_offline.eqrl.step_classifier import classifier_digest
from eqrl_offline.experiments.runner import Dispatcher
from eqrl_offline.sim.methods import parse_method


def eqrl_cmd(*args: str) -> list[str]:
    return [str(Path(sys.executable).with_name("eqrl")), *args]


def evaluated(out: Path, methods: dict[str, str | None], episodes: int, seed: int) -> dict | None:
    """The methods of an eval log in ``out`` that ran exactly these methods, episodes and seed, on the adaptors and
    classifiers as they are now (the weights' digests recorded in the log), else None (for --reuse)."""
    path = out / "summary.json"
    if not path.is_file():
        return None
    doc = json.loads(path.read_text())
    same = (set(doc["methods"]) == set(methods) and doc["eval_seeds"] == [seed]
            and all(m["episodes"] == episodes for m in doc["methods"].values()))
    info = doc.get("info", {})
    kinds = {n: parse_method(n if a is None else f"{n}={a}") for n, a in methods.items()}
    adaptors = {n: a for n, a in methods.items() if a and kinds[n].adaptor}
    classifiers = {n: kinds[n].classifier[0] for n in methods if kinds[n].classifier}
    current = {n: adaptor_digest(a.removeprefix("mode:")) for n, a in adaptors.items()}
    schedules = {n: "mode" if a.startswith("mode:") else "sample" for n, a in adaptors.items()}
    current_classifiers = {n: classifier_digest(a) for n, a in classifiers.items()}
    if "classifiers" in info:
        same_classifiers = info["classifiers"] == current_classifiers
    else:  # a log from before classifier digests were recorded: trusted only if every classifier is older than it
        same_classifiers = all(_older(Path(a) / CLASSIFIER_WEIGHTS, path) for a in classifiers.values())
    # a log that recorded no schedules is run again
    fresh = info.get("adaptors", {}) == current and info.get("schedules") == schedules and same_classifiers
    return doc["methods"] if same and fresh else None


def eval_cmd(task: str, sampler: str, methods: dict[str, str | None], episodes: int, seed: int, out: Path) -> list[str]:
    args = ["eval", "--sim", f"metaworld:{task}", "--sampler", sampler, "--episodes", str(episodes), "--seeds", str(seed),
            "--workers", "2", "--out", str(out), "--no-steps", "--reference", "none", "--force", "--allow-partial"]
    for name, path in methods.items():
        args += ["--method", name if path is None else f"{name}={path}"]
    return eqrl_cmd(*args)


def evaluate_all(jobs: list[tuple], dispatch: Dispatcher, reuse: bool) -> list[dict]:
    """Run the eval jobs ``(task, sampler, methods, episodes, seed, out)`` not already in their folder (each an
    ``eqrl eval --workers 2``, so 2 CPUs a run); returns every job's methods summary, in order."""
    todo = [j for j in jobs if not (reuse and evaluated(j[5], j[2], j[3], j[4]) is not None)]
    for j in jobs:
        if j not in todo:
            print(f"= reusing {j[5] / 'summary.json'}", flush=True)
    dispatch([eval_cmd(*j) for j in todo], num_cpus=2)
    return [json.loads((j[5] / "summary.json").read_text())["methods"] for j in jobs]


def seed_row(f: dict, curve: list[float], nfe_curve: list) -> dict:
    return {"success": f["success"], "n": f["episodes"], "rel_nfe": f["rel_nfe"], "time_s": f["time_s"],
            "time_s_by_profile": f.get("time_s_by_profile", {}),
            "auc": float(np.mean(curve)), "curve": curve, "mean_K": f["mean_K"], "mean_C": f["mean_C"], "nfe_curve": nfe_curve}


def _older(a: Path, b: Path) -> bool:
    """``a`` exists and was last written before ``b`` (a copy or a retrain makes it newer)."""
    return a.is_file() and a.stat().st_mtime < b.stat().st_mtime
