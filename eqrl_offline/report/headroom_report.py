"""``headroom-<name>.md`` + ``.json``: criterion (e) of one task and sampler (``analysis/headroom.py`` computes)."""

from __future__ import annotations

from pathlib import Path

from eqrl_offline.fsutil import write_json_atomic, write_text_atomic

LATENT_TEXT = {"gaussian": "w ~ N(0, I)", "zero": "w = 0"}


def _cell(r: dict) -> str:
    return f"{r['success']:.2f} ({r['successes']}/{r['episodes']})"


def _hull_text(hull: dict) -> str:
    if hull.get("lower") is None:
        return "no cell costs no more"
    if hull["lower"] == hull["upper"] or hull["weight"] >= 1.0:
        return f"`{hull['lower']}` alone, success {hull['hull_success']:.2f}: no coin with a dearer cell does better"
    return (f"a coin per episode between `{hull['lower']}` and `{hull['upper']}`, weight {hull['weight']:.2f} on the "
            f"first, success {hull['hull_success']:.2f}")


def headroom_lines(doc: dict, top: int = 8) -> list[str]:
    th = doc["thresholds"]
    lines = [f"# Headroom: {doc['task']} / {doc['label']}", "",
             "Criterion (e): a privileged schedule (K, C from the task's phase as the simulator's state tells it) "
             f"against the uniform (K, C) cells at no more amortized NFE. The pick is made on the calibration episodes "
             f"(eval seeds {doc['calibration']['eval_seeds']}); (e) passes when, on ≥ {th['min_held_out']} held-out "
             f"episodes each, the privileged pick is ≥ {th['min_headroom']:.2f} better than every uniform cell at no more "
             "NFE and than their time-sharing hull at its NFE, with p < α (the unit is the episode: the sampler is frozen "
             "and neither schedule is trained).", ""]
    for latent, e in doc["latents"].items():
        pick = e["pick"]
        lines += [f"## {LATENT_TEXT[latent]}", ""]
        if "held_out" in e:
            h = e["held_out"]
            c, one, hull = h["criterion"], h["criterion_single"], h["criterion_hull"]
            lines += ["| held-out | role | success | 95 % CI | rel. NFE | mean K | mean C |", "|---|---|---|---|---|---|---|"]
            roles = {h["phase"]["method"]: "privileged pick"}
            for cell in h["cells"]:
                roles.setdefault(cell["method"], "uniform cell, no more NFE" if cell["rel_nfe"] <= h["phase"]["rel_nfe"]
                                 + 1e-9 else "uniform cell (hull above)")
            for r in [h["phase"], *h["cells"]]:
                lines.append(f"| `{r['method']}` | {roles[r['method']]} | {_cell(r)} | [{r['ci'][0]:.2f}, {r['ci'][1]:.2f}] | "
                             f"{r['rel_nfe']:.3f} | {r['mean_K']:.2f} | {r['mean_C']:.2f} |")
            rival = f"`{one['rival']}`, the hardest of {one['rivals']}" if one.get("rival") else "none"
            lines += ["", f"- Against every uniform cell at no more NFE (hardest: {rival}): {one['value']:+.2f}, Fisher "
                          f"p = {one['p']:.3g} (largest p over the cells {one.get('p_max', one['p']):.3g}).",
                      f"- Against the uniform cells' time-sharing hull at the schedule's NFE ({_hull_text(hull)}): "
                      f"{hull['value']:+.2f}, z-test p = {hull['p']:.3g}.",
                      *([f"- The held-out run lacks {', '.join(h['lacking'])}, which cost no more than the schedule."]
                        if h["lacking"] else []),
                      f"- (e) needs both ≥ {th['min_headroom']:.2f} (point estimates) with p < "
                      f"{th.get('alpha_per_latent', th['alpha']):.3g} against no difference (α = {th['alpha']} split over "
                      f"the latents): **{'passes' if c['pass'] else 'fails'}**.", ""]
        lines += [f"Calibration: the {min(top, len(pick['candidates']))} privileged candidates with the largest margin "
                  f"over the uniform cells' time-sharing hull at their NFE (of {len(pick['candidates'])}; the pick is the "
                  "first):", "",
                  "| candidate | success | rel. NFE | best uniform at ≤ NFE | its success | margin | hull at its NFE | "
                  "margin to hull |", "|---|---|---|---|---|---|---|---|"]
        uni = {u["method"]: u for u in pick["uniform_cells"]}
        for r in pick["candidates"][:top]:
            lines.append(f"| `{r['method']}` | {_cell(r)} | {r['rel_nfe']:.3f} | `{r['rival']}` | "
                         f"{_cell(uni[r['rival']])} | {r['margin']:+.2f} | {r['hull']['success']:.2f} | "
                         f"{r['margin_hull']:+.2f} |")
        lines += ["", "Uniform cells on the calibration episodes:", "", "| cell | success | rel. NFE |", "|---|---|---|"]
        lines += [f"| `{u['method']}` | {_cell(u)} | {u['rel_nfe']:.3f} |" for u in pick["uniform_cells"]]
        lines.append("")
    return lines


def across_lines(doc: dict) -> list[str]:
    if not doc.get("across_latents"):
        return []
    lines = ["## Against the uniform cells of both latents", "",
             "Each pick against the time-sharing hull of every uniform cell on the held-out seeds, w ~ N(0, I) and "
             "w = 0 together (a fixed latent is as simple to choose as a fixed cell):", "",
             "| pick | success @ NFE | hull cells | hull success | Δ (z-test p) |", "|---|---|---|---|---|"]
    for latent, a in doc["across_latents"].items():
        p = doc["latents"][latent]["held_out"]["phase"]
        lines.append(f"| `{a['phase']}` | {p['success']:.2f} @ {p['rel_nfe']:.3f} | `{a['lower']}`, `{a['upper']}` | "
                     f"{a['hull_success']:.2f} | {a['value']:+.2f} ({a['p']:.3g}) |")
    return [*lines, ""]


def write_headroom_report(out_dir: Path, name: str, doc: dict) -> Path:
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    write_json_atomic(out_dir / f"headroom-{name}.json", doc)
    path = out_dir / f"headroom-{name}.md"
    write_text_atomic(path, "\n".join(headroom_lines(doc) + across_lines(doc)))
    return path
