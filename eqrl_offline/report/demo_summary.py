"""Write <out>/demo.md and print the five-line summary of ``make demo``."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from eqrl_offline.fsutil import write_text_atomic


def main(out: Path) -> None:
    s = json.loads((out / "eval" / "summary.json").read_text())
    m = s["methods"]
    d, e = m["dsrl"], m["eqrl"]
    lines = [
        f"success   DSRL {d['success']:.2f} [{d['ci'][0]:.2f}, {d['ci'][1]:.2f}]   EQRL {e['success']:.2f} [{e['ci'][0]:.2f}, {e['ci'][1]:.2f}]   ({e['success'] - d['success']:+.2f})",
        f"Rel. NFE  DSRL {d['rel_nfe']:.3f}   EQRL {e['rel_nfe']:.3f}   ({100 * (e['rel_nfe'] - d['rel_nfe']) / d['rel_nfe']:+.1f}%)",
        f"time (s)  DSRL {d['time_s']:.2f}   EQRL {e['time_s']:.2f}   ({100 * (e['time_s'] - d['time_s']) / d['time_s']:+.1f}%)",
        f"mean K/C  DSRL {d['mean_K']:.1f}/{d['mean_C']:.1f}   EQRL {e['mean_K']:.1f}/{e['mean_C']:.1f}",
        f"base (10, 20), Gaussian w: success {m['base']['success']:.2f}, {s['episodes']} held-out episodes each",
    ]
    doc = ["# Demo: the EQRL pipeline on peg-insert-side", "",
           "Produced by `make demo` (ingest, score, train-offline EQRL and DSRL, eval --sim, viz).", "", "```", *lines, "```", "",
           "- evaluation table and plots: [eval-peg-insert-side.md](eval-peg-insert-side.md)",
           "- scores analysis: [scores-store.md](scores-store.md)", f"- recording: `{out / 'demo.rrd'}` (open with `rerun`)", ""]
    write_text_atomic(out / "demo.md", "\n".join(doc))
    print(f"report: {out / 'demo.md'}\nrecording: {out / 'demo.rrd'}")
    print("\n".join(lines))


if __name__ == "__main__":
    main(Path(sys.argv[1]))
