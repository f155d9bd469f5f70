"""One success–NFE frontier per task (``eqrl report frontier``): the fixed cells of the fixed-schedule table, the
training-free peers (BID, AAC, DVAC, classifier-steps; ``eqrl/peers.py``, ``eqrl/step_classifier.py``) and the adaptors of eval logs, on the same held-out episodes.

NFE is amortized NFE per executed action, ΣNFE / ΣC, with everything a method spends (a peer's N samples count N·K).
A point is on the frontier when no other point has at least its success at no more NFE (and is better in one). Beside
each point: the best fixed cell at no more NFE, and the two-sided Fisher exact p of the point against it, so "beats a
uniform schedule" is said only at p < 0.05.
"""

from __future__ import annotations

import json
from pathlib import Path

from eqrl_offline.errors import EqrlError
from eqrl_offline.stats import fisher_p, verdict


def kind_of(name: str) -> str:
    if name.startswith(("bid:", "aac:", "dvac:", "classifier-steps", "fixed-zero:")):
        return "peer"
    if name.startswith("fixed:") or name in ("base", "base-zero"):
        return "fixed"
    return "adaptor"


def _load(path: Path) -> dict:
    try:
        return json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise EqrlError(path, f"not a readable JSON report ({e})") from None


def frontier_points(table: Path, evals: list[Path]) -> tuple[list[dict], dict]:
    """The points of ``table`` (a base-schedule JSON) and of every method of the eval logs, checked to share the
    task and the held-out seeds; returns the points and the shared provenance."""
    t = _load(table)
    if "cells" not in t:
        raise EqrlError(table, "not a fixed-schedule table (no 'cells'; make one with 'eqrl eval --fixed-grid')")
    points = [{"name": f"fixed:{c['K']},{c['C']}", "kind": "fixed", "success": c["success"], "ci": c["ci"],
               "nfe": c["rel_nfe"], "episodes": c["episodes"], "source": str(table), "mean_K": float(c["K"]),
               "mean_C": float(c["C"])} for c in t["cells"]]
    seen = {p["name"] for p in points}
    for d in evals:
        s = _load(Path(d) / "summary.json")
        env = s.get("env_seeds") or [None]
        seeds = f"eval seeds {s.get('eval_seeds')}, env seeds {env[0]}..{env[-1]}"  # as the table states its own
        if s.get("task") != t.get("task") or seeds != t.get("seeds"):
            raise EqrlError(d, f"eval of {s.get('task')} on {seeds}; the table is {t.get('task')} on {t.get('seeds')} "
                               "(a frontier needs the same held-out episodes)")
        for name, m in s["methods"].items():
            if name in seen:
                continue
            seen.add(name)
            points.append({"name": name, "kind": kind_of(name), "success": m["success"], "ci": m["ci"],
                           "nfe": m["rel_nfe"], "episodes": m["episodes"], "source": str(d),
                           "mean_K": m.get("mean_K"), "mean_C": m.get("mean_C")})
    return points, {"task": t.get("task"), "seeds": t.get("seeds"), "sampler": t.get("sampler")}


def on_frontier(points: list[dict]) -> set[str]:
    """Names of the points no other point dominates (success ≥ and NFE ≤, one of them strict)."""
    out = set()
    for p in points:
        if not any(q["success"] >= p["success"] and q["nfe"] <= p["nfe"] and
                   (q["success"] > p["success"] or q["nfe"] < p["nfe"]) for q in points):
            out.add(p["name"])
    return out


def against_fixed(p: dict, fixed: list[dict]) -> dict | None:
    """The best fixed cell at NFE ≤ the point's (ties: the cheaper), and the Fisher p of the point against it."""
    cheaper = [f for f in fixed if f["nfe"] <= p["nfe"] + 1e-12 and f["name"] != p["name"]]
    if not cheaper:
        return None
    best = max(cheaper, key=lambda f: (f["success"], -f["nfe"]))
    ps, pn = round(p["success"] * p["episodes"]), p["episodes"]
    fs, fn = round(best["success"] * best["episodes"]), best["episodes"]
    pv = fisher_p(ps, pn, fs, fn)
    diff = p["success"] - best["success"]
    return {"cell": best["name"], "success": best["success"], "nfe": best["nfe"], "diff": diff, "p_value": pv,
            "verdict": verdict(pv, diff)}


def frontier(table: Path, evals: list[Path]) -> dict:
    points, prov = frontier_points(table, evals)
    front = on_frontier(points)
    fixed = [p for p in points if p["kind"] == "fixed"]
    for p in points:
        p["on_frontier"] = p["name"] in front
        if p["kind"] != "fixed":
            p["vs_best_fixed_at_nfe"] = against_fixed(p, fixed)
    return {**prov, "table": str(table), "evals": [str(e) for e in evals],
            "points": sorted(points, key=lambda p: (p["nfe"], -p["success"]))}
