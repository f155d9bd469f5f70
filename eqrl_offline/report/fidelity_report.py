"""Writer of the proxy-fidelity report (``proxy/fidelity.py`` computes it)."""

from __future__ import annotations

from pathlib import Path

from eqrl_offline.fsutil import write_json_atomic, write_text_atomic
from eqrl_offline.naming import task_slug
from eqrl_offline.proxy.fidelity import VARIANTS


def variant_mark(v: str, doc: dict) -> str:
    marks = (["headline, fixed in advance"] if v == doc["headline"] else []) + (
        ["in-sample best"] if v == doc["in_sample_best"] else [])
    return f" ({'; '.join(marks)})" if marks else ""


def write_fidelity(doc: dict, table_name: str, out_dir: Path) -> None:
    """``proxy-fidelity-<task>.md`` + ``.json``."""
    name = f"proxy-fidelity-{task_slug(str(doc['task']))}" + (f"-{doc['label']}" if doc.get("label") else "")
    lines = [f"# Proxy fidelity: {doc['task']}", "",
             "Spearman rank correlation between each fixed (K, C) cell's proxy score (lower error = better) and that "
             f"cell's closed-loop success in `{table_name}`.", "", "| variant | Spearman |", "|---|---|"]
    lines = lines[:-2] + [f"Headline: `{doc['headline']}` (fixed in advance: the variant `eqrl recommend` ranks by) "
                          f"{doc['variants'][doc['headline']]:+.3f}; the best of the {len(doc['variants'])} variants on "
                          f"this very table, `{doc['in_sample_best']}` {doc['variants'][doc['in_sample_best']]:+.3f}, is "
                          "an in-sample pick.", ""] + lines[-2:]
    for v, r in sorted(doc["variants"].items(), key=lambda kv: -kv[1]):
        lines.append(f"| {v}{variant_mark(v, doc)} | {r:+.3f} |")
    lines += ["", "Variants (see `eqrl_offline/proxy/fidelity.py`): whole-chunk mse (K only), executed-prefix mse "
              "averaged over latent draws, best of draws (min over w, what a steering adaptor can reach), and both "
              "with the open-loop drift after the prefix added.", "",
              "Known trap: with noisy, multimodal demonstrations the mean-squared error against the one expert sample "
              "is lowest for the mode-averaging K = 1–2, while closed loop favours more steps.", "",
              "| K | C | " + " | ".join(VARIANTS) + " | success |", "|---" * (len(VARIANTS) + 3) + "|"]
    for c in doc["cells"]:
        lines.append(f"| {c['K']} | {c['C']} | " + " | ".join(f"{c[v]:.3f}" for v in VARIANTS) + f" | {c['success']:.2f} |")
    write_text_atomic(Path(out_dir) / f"{name}.md", "\n".join(lines) + "\n")
    write_json_atomic(Path(out_dir) / f"{name}.json", {k: doc[k] for k in ("task", "variants", "headline", "in_sample_best", "drift_weight")})
