"""``compute-sensitivity-<task>.md/.json``: where extra compute pays, measured by branching queries in the simulator
(``analysis/compute_sensitivity.py`` measures), against the adaptor's difficulty signals."""

from __future__ import annotations

from pathlib import Path

from eqrl_offline.fsutil import write_json_atomic, write_text_atomic

EXPECTED_SIGN = {"q_std": +1, "s": +1, "eqrl_K": +1, "eqrl_C": -1}
AGAINST = {"q_std": "Δ_K", "s": "Δ_K", "eqrl_K": "Δ_K", "eqrl_C": "Δ_C"}


def _rho(v: float | None) -> str:
    return "n/a (constant)" if v is None else f"{v:+.2f}"


def signal_verdict(name: str, rho: float | None, p: float | None) -> str:
    """Whether a signal tracks the ground truth: the expected sign at p < 0.05, else within noise."""
    if rho is None:
        return "undefined (one side constant)"
    if p is not None and p < 0.05:
        return "tracks it" if rho * EXPECTED_SIGN[name] > 0 else "tracks it the wrong way"
    return "within noise"


def write_sensitivity(out_dir: Path, name: str, doc: dict) -> Path:
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    k0, c0 = doc["k0"], doc["c0"]
    rows = [f"| {b} | ({k}, {c}) | {k / c:.3f} | {100 * doc['branch_success'][b]:.1f} % |" for b, (k, c) in doc["cells"].items()]
    f = doc["frac_states"]
    lines = [f"# Compute sensitivity: {doc['task']}", "",
             f"Ground truth in simulation. {doc['episodes']} held-out base episodes at (K0, C0) = ({k0}, {c0}) (eval seed "
             f"index {doc['eval_seed']}; {100 * doc['base_episode_success']:.0f} % succeeded) give {doc['states']} states: "
             f"every query point. Each state is restored exactly (reset with the episode's seed, replay of its actions, "
             f"checked against the logged observation); its query runs at one branch cell, every later query at "
             f"(K0, C0), {doc['rollouts']} rollouts per branch with fresh latent noise. Sampler `{doc['sampler']}`.", "",
             "| branch | cell (K, C) | NFE of the query (K / C) | success from the state, mean over states |",
             "|---|---|---|---|", *rows, "",
             "Per state: Δ_K = p(K_max, C0) − p(K_min, C0) (what this query's steps carry) and Δ_C = p(K0, C_min) − "
             "p(K0, C_max) (what re-planning sooner buys).", "",
             f"- states where cutting K to K_min hurts: {100 * f['k_cut_hurts']:.1f} %; where K_max beats K0: "
             f"{100 * f['k_more_helps']:.1f} %; where C_min beats C_max: {100 * f['shorter_c_helps']:.1f} %; where no "
             f"branch changes anything (Δ_K = Δ_C = 0): {100 * f['insensitive']:.1f} %.",
             f"- mean Δ_K {doc['mean_sensitivity']['k']:+.3f}, mean Δ_C {doc['mean_sensitivity']['c']:+.3f}.", ""]
    if doc.get("adaptor"):
        e = doc["eqrl"]
        lines += [f"## The adaptor's signals (`{doc['adaptor']}`)", "",
                  f"At these states its mode schedule has mean K {e['mean_K']:.2f}, mean C {e['mean_C']:.2f}, NFE "
                  f"{e['nfe']:.3f}. A signal tracks the ground truth when it rises with Δ_K (q_std, s, K) or falls with "
                  "Δ_C (C: shorter chunks where re-planning pays).", "",
                  "| signal | against | Spearman ρ | p | verdict |", "|---|---|---|---|---|"]
        for k, v in doc["spearman"].items():
            p = doc["spearman_p"][k]
            p_s = "" if p is None else ("< 0.001" if p < 0.001 else f"{p:.3f}")
            lines.append(f"| {k} | {AGAINST[k]} | {_rho(v)} | {p_s} | "
                         f"{signal_verdict(k, v, p)} |")
        lines.append("")
    o, oi, u = doc["oracle"], doc["oracle_in_sample"], doc["uniform_at_budget"]
    budget = "the adaptor's NFE at these states" if doc.get("adaptor") else "the base NFE K0 / C0"
    lines += ["## What allocation could give", "",
              f"At an NFE budget of {doc['budget_nfe']:.3f} ({budget}), one query per state:", "",
              "| allocation | success from the state | NFE |", "|---|---|---|",
              f"| base (K0, C0) everywhere | {100 * doc['branch_success']['base']:.1f} % | {k0 / c0:.3f} |"]
    if u is not None:
        lines.append(f"| best single branch within the budget: {u['branch']} ({u['K']}, {u['C']}) | "
                     f"{100 * u['success']:.1f} % | {u['nfe']:.3f} |")
    counts = ", ".join(f"{b} {n}" for b, n in oi["branch_counts"].items() if n)
    lines += [f"| oracle, chosen and scored on the same rollouts ({counts}; biased up) | {100 * oi['success']:.1f} % | "
              f"{oi['rel_nfe']:.3f} |"]
    if o.get("cross_fitted"):
        lines.append(f"| **oracle, cross-fitted** (chosen on half of each branch's rollouts, scored on the other half) | "
                     f"**{100 * o['success']:.1f} %** | {o['rel_nfe']:.3f} |")
    lines += ["", "The oracle bounds what per-query allocation can add at this budget: it deviates at one query per "
              "state, knowing that state's branch success rates, which no adaptor does. The cross-fitted row is the "
              "estimate to quote; the in-sample one profits from picking the luckiest branch.", ""]
    write_json_atomic(out_dir / f"{name}.json", doc)
    path = out_dir / f"{name}.md"
    write_text_atomic(path, "\n".join(lines))
    return path
