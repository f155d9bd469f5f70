"""Criterion (e) of the testbed: is there headroom for a non-uniform schedule at equal compute?

A learned allocator can only beat every uniform (K, C) cell if *some* schedule does. The privileged schedule
(``eqrl/privileged.py``) knows the task's phase from the simulator's own state; if it cannot beat the best uniform cell
at no more amortized NFE, no difficulty signal can, and a table of learned allocators measures noise.

The protocol, two eval runs of one frozen sampler on disjoint held-out seeds:

1. **calibration**: every uniform cell (``fixed:K,C`` / ``fixed-zero:K,C``) and every privileged candidate
   (``phase:...`` / ``phase-zero:...``) on the same episodes. Per latent (w ~ N(0, I), and w = 0) the pick is the
   candidate with the largest margin over the best uniform cell at no more NFE (:func:`headroom_pick`);
2. **held-out**: the two picks only, on ≥ 100 new episodes each; (e) passes when the privileged pick is at least
   :data:`MIN_HEADROOM` better, with a two-sided Fisher exact p < :data:`ALPHA`, at no more NFE than the cell's
   (:func:`criterion_e`).

Episodes are the unit of replication here: the sampler is frozen and neither schedule is trained, so the only
randomness is the env seed and the latent draw, independent per episode.
"""

from __future__ import annotations

from pathlib import Path

from eqrl_offline.errors import EqrlError
from eqrl_offline.fsutil import read_json_object
from eqrl_offline.stats import fisher_p, wilson_interval

MIN_HEADROOM = 0.10
ALPHA = 0.05
MIN_HELD_OUT = 100
NFE_TOL = 1e-9
LATENTS = {"gaussian": ("fixed:", "phase:"), "zero": ("fixed-zero:", "phase-zero:")}


def read_eval_summary(folder: Path, what: str) -> dict:
    """An eval folder's ``summary.json`` (``eqrl eval --out``); refused in one line otherwise."""
    doc = read_json_object(Path(folder) / "summary.json", what)
    if not isinstance(doc.get("methods"), dict) or "task" not in doc:
        raise EqrlError(Path(folder) / "summary.json", f"not an eval summary ({what}: expected 'task' and 'methods')")
    return doc


def _row(name: str, m: dict) -> dict:
    n = int(m["episodes"])
    return {"method": name, "episodes": n, "successes": round(float(m["success"]) * n), "success": float(m["success"]),
            "rel_nfe": float(m["rel_nfe"]), "mean_K": float(m.get("mean_K", 0.0)), "mean_C": float(m.get("mean_C", 0.0))}


def split_methods(methods: dict, latent: str) -> tuple[list[dict], list[dict]]:
    """The uniform cells and the privileged candidates of one latent among an eval summary's methods."""
    uni, pha = LATENTS[latent]
    uniform = [_row(n, m) for n, m in methods.items() if n.startswith(uni)]
    phase = [_row(n, m) for n, m in methods.items() if n.startswith(pha)]
    return uniform, phase


def best_uniform_at(uniform: list[dict], nfe: float) -> dict | None:
    """argmax success over the uniform cells with rel_nfe ≤ ``nfe`` (ties: the cheaper cell); None if none is."""
    ok = [u for u in uniform if u["rel_nfe"] <= nfe + NFE_TOL]
    return max(ok, key=lambda u: (u["success"], -u["rel_nfe"])) if ok else None


def uniform_hull_at(uniform: list[dict], nfe: float) -> dict | None:
    """The time-sharing frontier of the uniform cells at amortized NFE ``nfe``: a coin per episode between two cells
    spends and succeeds on average by their mixture, so

        hull(nfe) = max over cells a, b with nfe_a ≤ nfe ≤ nfe_b of  λ s_a + (1 − λ) s_b,  λ = (nfe_b − nfe) / (nfe_b − nfe_a)

    (a cell alone when nfe_a = nfe_b; the best cell at ≤ nfe when no cell costs more). None if no cell is ≤ nfe."""
    lower = [u for u in uniform if u["rel_nfe"] <= nfe + NFE_TOL]
    if not lower:
        return None
    best = best_uniform_at(uniform, nfe)
    out = {"success": best["success"], "lower": best["method"], "upper": best["method"], "weight": 1.0}
    for a in lower:
        for b in uniform:
            if b["rel_nfe"] > nfe + NFE_TOL and b["rel_nfe"] > a["rel_nfe"]:
                lam = (b["rel_nfe"] - nfe) / (b["rel_nfe"] - a["rel_nfe"])
                v = lam * a["success"] + (1 - lam) * b["success"]
                if v > out["success"] + 1e-12:
                    out = {"success": v, "lower": a["method"], "upper": b["method"], "weight": lam}
    return out


def headroom_pick(uniform: list[dict], phase: list[dict]) -> dict:
    """Per candidate p: margin(p) = success(p) − success(best uniform cell at ≤ rel_nfe(p)), and margin_hull(p) against
    the uniform cells' time-sharing frontier at rel_nfe(p) (:func:`uniform_hull_at`). The pick is argmax margin_hull
    (ties: the cheaper candidate): a schedule that only exploits a gap between the grid's NFE levels does not count.
    A candidate cheaper than every uniform cell, or dearer than every one (the frontier is unknown above the grid),
    is not eligible."""
    if not uniform or not phase:
        raise EqrlError("calibration", f"needs uniform cells and privileged candidates of one latent; got {len(uniform)} "
                                       f"uniform and {len(phase)} privileged")
    rows = []
    dearest = max(u["rel_nfe"] for u in uniform)
    for p in phase:
        u = best_uniform_at(uniform, p["rel_nfe"])
        if u is not None and p["rel_nfe"] <= dearest + NFE_TOL:
            h = uniform_hull_at(uniform, p["rel_nfe"])
            rows.append({**p, "rival": u["method"], "margin": p["success"] - u["success"], "hull": h,
                         "margin_hull": p["success"] - h["success"]})
    if not rows:
        raise EqrlError("calibration", "no privileged candidate lies within the uniform cells' NFE range; add cells")
    ranked = sorted(rows, key=lambda r: (-r["margin_hull"], r["rel_nfe"]))
    best = ranked[0]
    return {"phase": best["method"], "uniform": best["rival"], "margin": best["margin"],
            "hull": best["hull"], "margin_hull": best["margin_hull"], "candidates": ranked,
            "uniform_cells": sorted(uniform, key=lambda u: u["rel_nfe"])}


def pick_nfe(pick: dict) -> float:
    return next(r["rel_nfe"] for r in pick["candidates"] if r["method"] == pick["phase"])


def held_out_methods(pick: dict, nfe: float | None = None) -> list[str]:
    """What the held-out run evaluates: the privileged pick, every uniform cell that costs no more than ``nfe`` (by
    default the pick's calibration NFE; the claim is that it beats each of them), the cheapest cell that costs more,
    and the calibration hull's upper cell (the hull's partners above)."""
    nfe = pick_nfe(pick) if nfe is None else nfe
    cells = pick["uniform_cells"]
    above = sorted((u for u in cells if u["rel_nfe"] > nfe + NFE_TOL), key=lambda u: u["rel_nfe"])
    out = [pick["phase"], *(u["method"] for u in cells if u["rel_nfe"] <= nfe + NFE_TOL)]
    for m in ([above[0]["method"]] if above else []) + ([pick["hull"]["upper"]] if nfe == pick_nfe(pick) else []):
        if m not in out:
            out.append(m)
    return out


def criterion_e(phase: dict, uniform: dict, alpha: float = ALPHA) -> dict:
    """(e) against one uniform cell: success(privileged) − success(uniform) ≥ 0.10 (the point estimate) with a
    two-sided Fisher exact p < ``alpha`` against no difference, each on ≥ 100 held-out episodes, and
    rel_nfe(uniform) ≤ rel_nfe(privileged) (the cell spends no more than the schedule). Fisher's test takes the two
    arms as independent samples; they share their env seeds, which can only make it conservative."""
    diff = phase["success"] - uniform["success"]
    p = fisher_p(phase["successes"], phase["episodes"], uniform["successes"], uniform["episodes"])
    enough = min(phase["episodes"], uniform["episodes"]) >= MIN_HELD_OUT
    nfe_ok = uniform["rel_nfe"] <= phase["rel_nfe"] + NFE_TOL
    return {"value": diff, "p": p, "enough_episodes": enough, "nfe_ok": nfe_ok,
            "pass": bool(diff >= MIN_HEADROOM - 1e-9 and p < alpha and enough and nfe_ok)}


def criterion_e_every_cell(phase: dict, cells: list[dict], alpha: float = ALPHA) -> dict:
    """(e) against every uniform cell at no more NFE than the schedule's held-out NFE: an intersection-union test
    (the schedule must beat each one; no correction for their number), reported by the hardest rival (the smallest
    margin). Fails when no cell costs no more."""
    rivals = [u for u in cells if u["rel_nfe"] <= phase["rel_nfe"] + NFE_TOL]
    if not rivals:
        return {"value": float("nan"), "p": 1.0, "rival": None, "rivals": 0, "enough_episodes": False, "nfe_ok": False,
                "pass": False}
    each = {u["method"]: criterion_e(phase, u, alpha) for u in rivals}
    hardest = min(each, key=lambda m: each[m]["value"])
    return {**each[hardest], "rival": hardest, "rivals": len(rivals), "p_max": max(c["p"] for c in each.values()),
            "pass": all(c["pass"] for c in each.values())}


def criterion_e_hull(phase: dict, lower: dict, upper: dict, alpha: float = ALPHA) -> dict:
    """(e) against the time-sharing frontier: success(privileged) − [λ s_lower + (1 − λ) s_upper] ≥ 0.10 at the
    privileged schedule's held-out NFE (λ from the cells' NFE), two-sided z-test p < 0.05 with Agresti-Caffo rates
    ((x + 1) / (n + 2)) in the variance  Var = v_p + λ² v_lower + (1 − λ)² v_upper."""
    from scipy.stats import norm

    nfe = phase["rel_nfe"]
    inside = lower["rel_nfe"] <= nfe + NFE_TOL and nfe <= upper["rel_nfe"] + NFE_TOL  # else the hull is not known there
    if upper["rel_nfe"] <= lower["rel_nfe"] + NFE_TOL or nfe <= lower["rel_nfe"] + NFE_TOL:
        lam = 1.0
    else:
        lam = min(1.0, max(0.0, (upper["rel_nfe"] - nfe) / (upper["rel_nfe"] - lower["rel_nfe"])))
    hull = lam * lower["success"] + (1 - lam) * upper["success"]

    def var(r: dict) -> float:
        q = (r["successes"] + 1) / (r["episodes"] + 2)
        return q * (1 - q) / r["episodes"]

    sd = (var(phase) + lam**2 * var(lower) + (1 - lam) ** 2 * var(upper)) ** 0.5
    diff = phase["success"] - hull
    p = float(2 * norm.sf(abs(diff) / sd))
    enough = min(phase["episodes"], lower["episodes"], upper["episodes"]) >= MIN_HELD_OUT
    return {"value": diff, "hull_success": hull, "weight": lam, "p": p, "enough_episodes": enough, "nfe_inside": inside,
            "lower": lower["method"], "upper": upper["method"],
            "pass": bool(diff >= MIN_HEADROOM - 1e-9 and p < alpha and enough and inside)}


def merge_calibration(folders: list[Path], what: str = "the calibration eval", flag: str = "calibration") -> dict:
    """The eval runs of one task and sampler (e.g. one per latent) as one summary; a method in two runs, or
    runs of different tasks or samplers, are refused."""
    if not folders:
        raise EqrlError("CALIBRATION", "no calibration eval folder given")
    docs = [read_eval_summary(f, what) for f in folders]
    first = docs[0]
    merged = {**first, "methods": {}, "env_seeds": [], "eval_seeds": []}
    for f, d in zip(folders, docs, strict=True):
        if d["task"] != first["task"] or Path(str(d.get("sampler"))).name != Path(str(first.get("sampler"))).name:
            raise EqrlError(f, f"is an eval of {d['task']} / {d.get('sampler')}; {folders[0]} is of {first['task']} / "
                               f"{first.get('sampler')}")
        twice = set(d["methods"]) & set(merged["methods"])
        if twice:
            raise EqrlError(f, f"method {sorted(twice)[0]} is in two {flag} runs")
        merged["methods"].update(d["methods"])
        merged["env_seeds"] += list(d.get("env_seeds") or [])
        merged["eval_seeds"] += [s for s in (d.get("eval_seeds") or []) if s not in merged["eval_seeds"]]
    return merged


def headroom_doc(calibration: list[Path], held_out: list[Path] = (), sampler_label: str | None = None) -> dict:
    """The calibration picks per latent and, with ``held_out`` (one or more eval folders on other seeds), criterion
    (e) on the held-out runs of the picks."""
    cal = merge_calibration(list(calibration))
    held_out = list(held_out)
    held = merge_calibration(held_out, "the held-out eval", "--held-out") if held_out else None
    if held is not None:
        if held["task"] != cal["task"] or Path(str(held.get("sampler"))).name != Path(str(cal.get("sampler"))).name:
            raise EqrlError(held_out[0], f"is an eval of {held['task']} / {held.get('sampler')}; the calibration is of "
                                         f"{cal['task']} / {cal.get('sampler')}")
        overlap = set(held.get("env_seeds") or []) & set(cal.get("env_seeds") or [])
        if overlap:
            raise EqrlError(held_out[0], f"shares {len(overlap)} env seed(s) with the calibration run; use other --seeds")
    out = {"task": cal["task"], "sampler": cal.get("sampler"), "label": sampler_label or Path(str(cal.get("sampler"))).name,
           "calibration": {"folders": [str(c) for c in calibration], "eval_seeds": cal.get("eval_seeds")},
           "thresholds": {"min_headroom": MIN_HEADROOM, "alpha": ALPHA, "min_held_out": MIN_HELD_OUT}, "latents": {}}
    present = [lat for lat in LATENTS if any(split_methods(cal["methods"], lat))]
    alpha = ALPHA / max(1, len(present))  # Bonferroni over the latents: (e) passes when either one does
    out["thresholds"]["alpha_per_latent"] = alpha
    for latent in present:
        uniform, phase = split_methods(cal["methods"], latent)
        pick = headroom_pick(uniform, phase)
        entry = {"pick": pick}
        if held is not None:
            need = held_out_methods(pick)  # the cells of the other latent's NFE are looked for, not required
            missing = [m for m in need if m not in held["methods"]]
            if missing:
                raise EqrlError(held_out[0], f"has no method {', '.join(missing)} (the calibration's {latent} picks; "
                                             "'eqrl report headroom --picks' lists them)")
            entry["held_out"] = held_out_entry(pick, held, held_out, alpha)
        out["latents"][latent] = entry
    if not out["latents"]:
        raise EqrlError(calibration[0], "has no fixed:/fixed-zero: cells and phase:/phase-zero: candidates")
    if held is not None:
        crits = {lat: e["held_out"]["criterion"] for lat, e in out["latents"].items()}
        lat = max(crits, key=lambda k: (crits[k]["pass"], crits[k]["value"]))
        out["criterion"] = {**crits[lat], "latent": lat}
        if len(out["latents"]) > 1:
            out["across_latents"] = across_latents(out["latents"], alpha)
    return out


def across_latents(latents: dict, alpha: float) -> dict:
    """Each latent's privileged pick against the time-sharing hull of every uniform cell of *both* latents on the
    held-out seeds (w ~ N(0, I) and w = 0 are both something a user can fix without training): headroom that only
    exists against the weaker latent's cells is no headroom for a schedule that can also choose its latent. Reported
    beside (e), which compares within one latent as specified."""
    cells = [c for e in latents.values() for c in e["held_out"]["cells"]]
    out = {}
    for latent, e in latents.items():
        p = e["held_out"]["phase"]
        h = uniform_hull_at(cells, p["rel_nfe"])
        if h is None:
            continue
        by = {c["method"]: c for c in cells}
        out[latent] = {"phase": p["method"], **criterion_e_hull(p, by[h["lower"]], by[h["upper"]], alpha)}
    return out


def held_out_entry(pick: dict, held: dict, folders: list[Path], alpha: float) -> dict:
    """Criterion (e) of one latent on the held-out runs: the pick against every uniform cell at no more NFE (all run
    on the held-out seeds) and against their time-sharing hull there, both at ``alpha``."""
    uni_prefix = next(cell for cell, phase in LATENTS.values() if pick["phase"].startswith(phase))
    rows = {m: _row(m, v) for m, v in held["methods"].items()}
    for r in rows.values():
        r["ci"] = list(wilson_interval(r["successes"], r["episodes"]))
    p = rows[pick["phase"]]
    cells = [r for m, r in rows.items() if m.startswith(uni_prefix)]
    cal_cells = {u["method"] for u in pick["uniform_cells"] if u["rel_nfe"] <= p["rel_nfe"] + NFE_TOL}
    lacking = sorted(cal_cells - {c["method"] for c in cells})
    every = criterion_e_every_cell(p, cells, alpha)
    h = uniform_hull_at(cells, p["rel_nfe"])
    hull = criterion_e_hull(p, rows[h["lower"]], rows[h["upper"]], alpha) if h else {
        "value": float("nan"), "p": 1.0, "pass": False, "hull_success": float("nan"), "weight": 1.0}
    ok = every["pass"] and hull["pass"] and not lacking
    return {"folders": [str(f) for f in folders], "eval_seeds": held.get("eval_seeds"), "phase": p,
            "uniform": rows[every["rival"]] if every["rival"] else None, "cells": sorted(cells, key=lambda c: c["rel_nfe"]),
            "hull_lower": rows[h["lower"]] if h else None, "hull_upper": rows[h["upper"]] if h else None,
            "lacking": lacking, "criterion_single": every, "criterion_hull": hull,
            "criterion": {**every, "pass": ok, "value_hull": hull["value"], "p_hull": hull["p"]}}


def read_headroom(path: Path) -> dict:
    doc = read_json_object(Path(path), "a headroom report")
    if "task" not in doc or not isinstance(doc.get("latents"), dict):
        raise EqrlError(path, "not a headroom report (expected 'task' and 'latents', written by 'eqrl report headroom')")
    if "criterion" not in doc:
        raise EqrlError(path, "has calibration picks only; criterion (e) needs the held-out run (--held-out)")
    return doc
