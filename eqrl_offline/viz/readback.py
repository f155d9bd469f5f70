"""Read a .rrd back through the installed ``rerun rrd print`` CLI: entity paths and scalar values per frame."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

from eqrl_offline.errors import EqrlError

_ENTITY = re.compile(r"\* entity_path: (\S+)")
_ROW = re.compile(r"│ │ row_\S+\s+┆\s+(-?\d+)\s+┆.*┆\s+\[([^\]]*)\]\s+│ │")


def rerun_cli() -> str:
    exe = Path(sys.executable).with_name("rerun")
    if exe.exists():
        return str(exe)
    found = shutil.which("rerun")
    if not found:
        raise EqrlError("rerun", "the rerun CLI is not installed (it comes with rerun-sdk)")
    return found


def verify(path: Path) -> None:
    r = subprocess.run([rerun_cli(), "rrd", "verify", str(path)], capture_output=True, text=True)
    if r.returncode != 0:
        raise EqrlError(path, f"not a valid Rerun recording ({(r.stderr or r.stdout).strip().splitlines()[-1][:160]})")


def read_scalars(path: Path) -> dict[str, list[tuple[int, list[float]]]]:
    """{entity_path: [(frame, [values])]} for every Scalars entity in the recording."""
    r = subprocess.run([rerun_cli(), "rrd", "print", "-vvv", str(path)], capture_output=True, text=True)
    if r.returncode != 0:
        raise EqrlError(path, "rerun rrd print failed")
    out: dict[str, list[tuple[int, list[float]]]] = {}
    entity = None
    for line in r.stdout.splitlines():
        m = _ENTITY.search(line)
        if m:
            entity = m.group(1)
            out.setdefault(entity, [])
            continue
        m = _ROW.search(line)
        if m and entity is not None:
            try:
                vals = [float(v) for v in m.group(2).split(",") if v.strip()]
            except ValueError:
                continue
            out[entity].append((int(m.group(1)), vals))
    return out
