"""Write <out>/demo.md and print the summary of ``make demo``: EQRL against DSRL over the training seeds.

Each method family (``eqrl-s0``, ``eqrl-s1``, … → ``eqrl``) is reported by its mean over training seeds with the
range over seeds, and its success pooled over all held-out episodes with a Wilson interval. The verdict on the success
difference is made at the seed level, the unit of replication (``stats.seed_level_verdict``: a permutation test over
the training seeds, with the smallest p the seed count allows and the minimum detectable effect); the Fisher p on
pooled episodes is printed beside it, marked as such, since it treats episodes of one seed as independent.
"""

from __future__ import annotations

import json
import re
import sys
from pathlib import Path

import numpy as np

from eqrl_offline.fsutil import write_text_atomic
from eqrl_offline.report.format import delta_pct
from eqrl_offline.stats import fisher_p, seed_level_verdict, wilson_interval
from eqrl_offline.stats import verdict as sig_verdict


def families(methods: dict) -> dict[str, dict]:
    """Per family: the per-seed rows, pooled successes / episodes, and means."""
    out: dict[str, dict] = {}
    for name, m in methods.items():
        fam = re.sub(r"-s\d+$", "", name)
        out.setdefault(fam, {"seeds": []})["seeds"].append(m)
    for f in out.values():
        rows = f["seeds"]
        f["successes"] = int(round(sum(r["success"] * r["episodes"] for r in rows)))
        f["episodes"] = sum(r["episodes"] for r in rows)
        f["ci"] = wilson_interval(f["successes"], f["episodes"])
        for k in ("success", "rel_nfe", "time_s", "mean_K", "mean_C"):
            v = np.array([r[k] for r in rows])
            f[k], f[f"{k}_lo"], f[f"{k}_hi"] = float(v.mean()), float(v.min()), float(v.max())
    return out


def summary_lines(fams: dict, episodes: int, numerics: dict | None = None) -> list[str]:
    d, e = fams["dsrl"], fams["eqrl"]
    n = len(e["seeds"])
    p = fisher_p(e["successes"], e["episodes"], d["successes"], d["episodes"])
    per_seed = {f: [(int(round(r["success"] * r["episodes"])), r["episodes"]) for r in fams[f]["seeds"]]
                for f in ("eqrl", "dsrl")}
    sl = seed_level_verdict(per_seed["eqrl"], per_seed["dsrl"])
    mde = "none at these seeds" if sl["mde_80"] == float("inf") else f"{sl['mde_80']:.2f}"

    def row(f: dict, k: str, fmt: str) -> str:
        return f"{f[k]:{fmt}} [{f[f'{k}_lo']:{fmt}}, {f[f'{k}_hi']:{fmt}}]"

    def seeds(f: str) -> str:
        return " / ".join(f"{r:.2f}" for r in sl[f"{'a' if f == 'eqrl' else 'b'}_per_seed"])

    mode = f"numerics: {numerics.get('mode', '?')} (MKL_CBWR={numerics.get('mkl_cbwr', '?')})" if numerics else None
    return [
        f"training seeds: {n} each; {episodes} held-out episodes per seed; [min, max] over seeds",
        *([mode] if mode else []),
        f"success   DSRL {row(d, 'success', '.2f')}   EQRL {row(e, 'success', '.2f')}   "
        f"(EQRL - DSRL {e['success'] - d['success']:+.2f})",
        f"per seed  DSRL {seeds('dsrl')}   EQRL {seeds('eqrl')}",
        f"verdict (seed level, permutation over {n} vs {len(d['seeds'])} seeds): p = {sl['p_value']:.2f}, "
        f"{sl['verdict']}; the smallest p these seeds allow is {sl['smallest_p']:.2f}, detectable at 80 % power: {mde}",
        f"pooled-episode Fisher p = {p:.3f} ({sig_verdict(p, e['success'] - d['success'])} if episodes were independent)",
        f"Rel. NFE  DSRL {row(d, 'rel_nfe', '.3f')}   EQRL {row(e, 'rel_nfe', '.3f')}  {delta_pct(e['rel_nfe'], d['rel_nfe'])}",
        f"time (s)  DSRL {row(d, 'time_s', '.2f')}   EQRL {row(e, 'time_s', '.2f')}  {delta_pct(e['time_s'], d['time_s'])}",
        f"mean K/C  DSRL {d['mean_K']:.1f}/{d['mean_C']:.1f}   EQRL {e['mean_K']:.1f}/{e['mean_C']:.1f}",
        f"pooled success [95% CI]  DSRL {d['successes']}/{d['episodes']} [{d['ci'][0]:.2f}, {d['ci'][1]:.2f}]   "
        f"EQRL {e['successes']}/{e['episodes']} [{e['ci'][0]:.2f}, {e['ci'][1]:.2f}]",
        f"base (10, 20), Gaussian w: success {fams['base']['success']:.2f}",
    ]


def main(out: Path) -> None:
    s = json.loads((out / "eval" / "summary.json").read_text())
    lines = summary_lines(families(s["methods"]), s["episodes"], s.get("info", {}).get("numerics"))
    doc = ["# Demo: the EQRL pipeline on peg-insert-side", "",
           "Produced by `make demo` (ingest, score, train-offline EQRL and DSRL over 3 training seeds, eval --sim, viz).", "",
           "```", *lines, "```", "",
           "- evaluation table and plots: [eval-peg-insert-side.md](eval-peg-insert-side.md)",
           "- scores analysis: [scores-store.md](scores-store.md)", f"- recording: `{out / 'demo.rrd'}` (open with `rerun`)", ""]
    write_text_atomic(out / "demo.md", "\n".join(doc))
    print(f"report: {out / 'demo.md'}\nrecording: {out / 'demo.rrd'}")
    print("\n".join(lines))


if __name__ == "__main__":
    main(Path(sys.argv[1]))
