"""Compare the JSON reports of two report folders (e.g. make bench-quick before and after a change).

    python scripts/compare_reports.py OLD_DIR NEW_DIR [--tol 0]

Every number is compared except the measured ones (throughput, wall and modeled time, latency), which move from run to
run on any machine. Prints each differing field and exits 1 if any differs by more than --tol.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

TIMED = re.compile(r"(per_s|_s$|seconds|latency|time|speedup|ratio|hours|fraction|inference|ms_per|wall|nfe_per_s|_ms)")


def flatten(x, prefix=""):
    if isinstance(x, dict):
        for k, v in x.items():
            yield from flatten(v, f"{prefix}.{k}" if prefix else str(k))
    elif isinstance(x, list):
        for i, v in enumerate(x):
            yield from flatten(v, f"{prefix}[{i}]")
    else:
        yield prefix, x


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("old", type=Path)
    ap.add_argument("new", type=Path)
    ap.add_argument("--tol", type=float, default=0.0)
    a = ap.parse_args()
    bad = compared = 0
    for old in sorted(a.old.glob("*.json")):
        new = a.new / old.name
        if not new.is_file():
            print(f"{old.name}: missing in {a.new}")
            bad += 1
            continue
        o, n = dict(flatten(json.loads(old.read_text()))), dict(flatten(json.loads(new.read_text())))
        for k in sorted(set(o) | set(n)):
            if TIMED.search(k.split(".")[-1].split("[")[0]) or TIMED.search(k):
                continue
            compared += 1
            x, y = o.get(k), n.get(k)
            if isinstance(x, int | float) and isinstance(y, int | float) and not isinstance(x, bool):
                if abs(x - y) > a.tol:
                    print(f"{old.name}: {k}: {x} -> {y}")
                    bad += 1
            elif x != y:
                print(f"{old.name}: {k}: {x!r} -> {y!r}")
                bad += 1
    print(f"{compared} fields compared, {bad} differ")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
