"""``step-preference-<task>[-<label>].md/.json``: where the offline training reward wants more steps
(``analysis/step_preference.py`` computes)."""

from __future__ import annotations

from pathlib import Path

from eqrl_offline.fsutil import write_json_atomic, write_text_atomic


def write_step_preference(out_dir: Path, name: str, doc: dict) -> Path:
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    k0, kf, c0 = doc["k0"], doc["k_few"], doc["c0"]
    best = ", ".join(f"K = {k}: {n}" for k, n in doc["best_k_states"].items())
    lines = [f"# Offline step preference: {doc.get('task', name)}", "",
             f"Per scored expert state, the offline MDP's per-query proxy reward at (K0, C0) = ({k0}, {c0}) against "
             f"K = {kf} at C0, from `{doc.get('scores', '')}` ({doc['states']} states).", "",
             "| | mean over latent draws | best draw (what steering w can reach) |", "|---|---|---|",
             f"| states where K0 beats K = {kf} | {doc['frac_more_steps_better']:.1%} | {doc['frac_more_steps_better_best_draw']:.1%} |",
             f"| Spearman(gain, proxy hardness) | {doc['spearman_gain_vs_proxy_hardness']:+.2f} | "
             f"{doc['spearman_gain_best_vs_proxy_hardness']:+.2f} |", "",
             f"Best K per state (lowest mean-draw executed error at C0): {best}.", ""]
    write_json_atomic(out_dir / f"{name}.json", doc)
    path = out_dir / f"{name}.md"
    write_text_atomic(path, "\n".join(lines))
    return path
