"""Dispatch independent experiment runs (one CLI command each) on this machine or on Ray.

    dispatch(cmds, engine="local")          two commands at a time, one per core (each run is single-threaded)
    dispatch(cmds, engine="ray", address=)  every command a Ray task (``num_cpus`` each); a cluster shares the paths

A failed run is retried once and then reported (``RunFailed`` names it); each record holds the command, its wall time
and its attempts, so a driver can report runs per hour and project them to more nodes (``project_runs_per_h``).
"""

from __future__ import annotations

import json
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path


@dataclass
class RunRecord:
    cmd: list[str]
    seconds: float = 0.0
    attempts: int = 0
    returncode: int = 0
    stderr_tail: str = ""


class RunFailed(RuntimeError):
    def __init__(self, records: list[RunRecord]):
        self.records = records
        first = records[0]
        super().__init__(f"{len(records)} run(s) failed after a retry; first: {' '.join(first.cmd)} "
                         f"(exit {first.returncode}): {first.stderr_tail[-300:]}")


def _run_once(cmd: list[str]) -> tuple[int, float, str]:
    t0 = time.perf_counter()
    p = subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    return p.returncode, time.perf_counter() - t0, (p.stderr or "")[-2000:]


def _local(cmds: list[list[str]], width: int) -> list[RunRecord]:
    from concurrent.futures import ThreadPoolExecutor

    def one(cmd: list[str]) -> RunRecord:
        rec = RunRecord(cmd)
        for _ in range(2):
            print("+", " ".join(cmd), flush=True)
            rec.returncode, sec, rec.stderr_tail = _run_once(cmd)
            rec.seconds += sec
            rec.attempts += 1
            if rec.returncode == 0:
                break
        return rec

    with ThreadPoolExecutor(max_workers=width) as pool:
        return list(pool.map(one, cmds))


def _ray(cmds: list[list[str]], address: str | None, num_cpus: float, cpus: int | None) -> list[RunRecord]:
    import ray

    from eqrl_offline.scale.ray_engine import init_ray

    init_ray(address, num_cpus=cpus)
    task = ray.remote(num_cpus=num_cpus, max_retries=0)(_run_once)
    records = [RunRecord(c) for c in cmds]
    pending = {task.remote(c): i for i, c in enumerate(cmds)}
    while pending:
        done, _ = ray.wait(list(pending), num_returns=1)
        i = pending.pop(done[0])
        rec = records[i]
        rec.returncode, sec, rec.stderr_tail = ray.get(done[0])
        rec.seconds += sec
        rec.attempts += 1
        print(f"{'=' if rec.returncode == 0 else '!'} {' '.join(rec.cmd)} ({sec:.0f} s)", flush=True)
        if rec.returncode != 0 and rec.attempts < 2:
            pending[task.remote(rec.cmd)] = i  # retried once
    return records


@dataclass
class Dispatcher:
    """Where runs go: ``engine`` local (``width`` at a time) or ray (``address`` of a cluster, else a local Ray of
    ``width`` CPUs). Every record of every call is kept for the runs-per-hour figures."""

    engine: str = "local"
    address: str | None = None
    width: int = 2
    records: list[RunRecord] = field(default_factory=list)
    wall: float = 0.0
    log: Path | None = None  # one JSON line per wave (runs, wall and run seconds), appended across re-runs

    def __call__(self, cmds: list[list[str]], num_cpus: float = 1.0) -> list[RunRecord]:
        if not cmds:
            return []
        t0 = time.perf_counter()
        if self.engine == "ray":
            recs = _ray(cmds, self.address, num_cpus, None if self.address else self.width)
        else:
            recs = _local(cmds, max(1, int(self.width // num_cpus)))
        wave = time.perf_counter() - t0
        self.wall += wave
        self.records += recs
        if self.log is not None:
            self.log.parent.mkdir(parents=True, exist_ok=True)
            with self.log.open("a") as f:
                f.write(json.dumps({"runs": len(recs), "wall_s": wave, "run_s": sum(r.seconds for r in recs),
                                    "engine": self.engine, "width": self.width}) + "\n")
        failed = [r for r in recs if r.returncode != 0]
        if failed:
            raise RunFailed(failed)
        return recs

    def runs_per_h(self) -> float:
        return 3600.0 * len(self.records) / self.wall if self.wall else 0.0


def compute_record(log: Path) -> dict | None:
    """What a driver's runs cost over every invocation that appended to ``log``: runs, wall hours, runs per hour."""
    if not log.is_file():
        return None
    waves = [json.loads(line) for line in log.read_text().splitlines() if line.strip()]
    runs, wall = sum(w["runs"] for w in waves), sum(w["wall_s"] for w in waves)
    return {"runs": runs, "wall_h": wall / 3600, "runs_per_h": 3600 * runs / wall if wall else 0.0,
            "run_h": sum(w["run_s"] for w in waves) / 3600, "waves": len(waves)}


def project_runs_per_h(records: list[RunRecord], wall: float, cpus: int, nodes: int, cpus_per_node: int) -> float:
    """Runs per hour on ``nodes`` × ``cpus_per_node`` CPUs, from the measured mean run cost c and the measured
    dispatch overhead o per run (the wall this machine's ``cpus`` spent beyond the runs themselves, shared out):
    3600 · nodes · cpus_per_node / (c + o)."""
    if not records:
        return 0.0
    cost = sum(r.seconds for r in records) / len(records)
    overhead = max(wall * cpus - sum(r.seconds for r in records), 0.0) / len(records)
    return 3600.0 * nodes * cpus_per_node / (cost + overhead)
