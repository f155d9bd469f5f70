"""The testbed criterion: is a (task, frozen sampler) in the paper's regime, where cutting compute hurts?

Computed from a fixed-schedule table (``base-schedule-*.json``: closed-loop success at each fixed (K, C)), at the
preset's base schedule (K0, C0). The paper's premise (Section 3) is that the base policy runs at K0 because fewer
steps lose success, and that C matters; a testbed where K = 1-2 does as well as K0 cannot tell difficulty-aware
allocation from a uniform cut. One function per criterion, its rule as its docstring.
"""

from __future__ import annotations

from pathlib import Path

from eqrl_offline.analysis.headroom import MIN_HEADROOM
from eqrl_offline.errors import EqrlError
from eqrl_offline.fsutil import read_json_object

MIN_BASE_SUCCESS = 0.7  # (a)
MIN_FEW_STEP_DROP = 0.2  # (b)
MAX_GAP_TO_BEST_K = 0.05  # (c)
MIN_C_SPREAD = 0.15  # (d)
FEW_STEPS = (1, 2)
BELOW_CEILING = (0.30, 0.90)  # DSRL at (K0, C0): a headline task leaves room above the strongest simple baseline


def _cell(by: dict, k: int, c: int, where: str) -> float:
    if (k, c) not in by:
        have = ", ".join(f"({a}, {b})" for a, b in sorted(by))
        raise EqrlError(where, f"the table has no cell (K={k}, C={c}); cells: {have}")
    return float(by[(k, c)]["success"])


def criterion_a(by: dict, k0: int, c0: int, where: str = "table") -> dict:
    """(a) The base schedule works: success(K0, C0) >= 0.7."""
    v = _cell(by, k0, c0, where)
    return {"value": v, "pass": v >= MIN_BASE_SUCCESS}


def criterion_b(by: dict, k0: int, c0: int, where: str = "table") -> dict:
    """(b) Fewer steps hurt: success(K0, C0) - success(K, C0) >= 0.2 for K = 1 and K = 2.

    value = success(K0, C0) - max(success(1, C0), success(2, C0)), the smaller of the two drops.
    """
    base = _cell(by, k0, c0, where)
    v = base - max(_cell(by, k, c0, where) for k in FEW_STEPS)
    return {"value": v, "pass": v >= MIN_FEW_STEP_DROP - 1e-9}


def criterion_c(by: dict, k0: int, c0: int, where: str = "table") -> dict:
    """(c) K0 is a sensible operating point: max_K success(K, C0) - success(K0, C0) <= 0.05 (value = that gap)."""
    ks = sorted(k for k, c in by if c == c0)
    v = max(_cell(by, k, c0, where) for k in ks) - _cell(by, k0, c0, where)
    return {"value": v, "pass": v <= MAX_GAP_TO_BEST_K + 1e-9}


def criterion_d(by: dict, k0: int, c0: int, where: str = "table") -> dict:
    """(d) C matters: max_C success(K0, C) - min_C success(K0, C) >= 0.15 (value = that spread)."""
    cs = sorted(c for k, c in by if k == k0)
    if len(cs) < 2:
        raise EqrlError(where, f"the table has {len(cs)} C value(s) at K0={k0}; criterion (d) needs at least 2")
    vals = [_cell(by, k0, c, where) for c in cs]
    v = max(vals) - min(vals)
    return {"value": v, "pass": v >= MIN_C_SPREAD - 1e-9}


CRITERIA = {"a": criterion_a, "b": criterion_b, "c": criterion_c, "d": criterion_d}


def judge_table(cells: list[dict], k0: int, c0: int, where: str = "table") -> dict:
    """All four criteria of one fixed-schedule table; ``pass`` when every one passes."""
    by = {(int(c["K"]), int(c["C"])): c for c in cells}
    crit = {name: fn(by, k0, c0, where) for name, fn in CRITERIA.items()}
    return {"k0": k0, "c0": c0, "criteria": crit, "pass": all(c["pass"] for c in crit.values())}


def read_table(path: Path) -> dict:
    """A ``base-schedule-*.json`` written by ``eqrl eval --fixed-grid --report-dir``; refused in one line otherwise."""
    doc = read_json_object(Path(path), "a fixed-schedule table")
    if not isinstance(doc.get("cells"), list) or not doc["cells"] or "task" not in doc:
        raise EqrlError(path, "not a fixed-schedule table (expected 'task' and a non-empty 'cells' list)")
    return doc


def criterion_e(headroom: dict | None, path: str | None = None) -> dict:
    """(e) There is headroom: a privileged phase schedule beats the best uniform cell at no more NFE by ≥ 0.10 with
    p < 0.05 on held-out episodes (``analysis/headroom.py``, either latent); ``measured: False`` without a report."""
    if headroom is None:
        return {"measured": False, "pass": False}
    c = headroom["criterion"]
    latents = {}
    for latent, e in headroom["latents"].items():
        h = e["held_out"]
        one, hull = h["criterion_single"], h["criterion_hull"]
        latents[latent] = {
            **{k: {f: h[k][f] for f in ("method", "success", "successes", "episodes", "rel_nfe")} if h[k] else None
               for k in ("phase", "uniform")},
            "value": one["value"], "p": one["p"], "value_hull": hull["value"], "p_hull": hull["p"],
            "hull_success": hull["hull_success"], "pass": bool(h["criterion"]["pass"]),
            **({"value_across_latents": headroom["across_latents"][latent]["value"],
                "p_across_latents": headroom["across_latents"][latent]["p"]}
               if latent in headroom.get("across_latents", {}) else {})}
    return {"measured": True, "value": c["value"], "p": c["p"], "pass": bool(c["pass"]), "report": path,
            "latents": latents}


DSRL_RECORD = "dsrl-check"  # <report dir>/dsrl-check-<task>-<sampler>.json: a DSRL eval's per-seed figures, kept


def read_dsrl(path: Path, k0: int, c0: int, bases: dict[str, tuple[int, int]] | None = None) -> tuple[str, str, dict]:
    """(task, sampler folder name, entry) of an eval folder of DSRL adaptors at (K0, C0) (its task's own base in
    ``bases``): its methods named ``dsrl*``, one per training seed; a DSRL method at another cell is refused by name.
    A ``dsrl-check-*.json`` record (:func:`dsrl_record`, what ``eqrl report testbed`` keeps of each folder it read)
    stands for its folder."""
    path = Path(path)
    if path.is_file():
        rec = read_json_object(path, "a DSRL record (dsrl-check-*.json, from 'eqrl report testbed')")
        missing = [k for k in ("task", "sampler", "k0", "c0", "per_seed", "episodes", "report") if k not in rec]
        if missing:
            raise EqrlError(path, f"not a DSRL record: no {', '.join(missing)}")
        seeds = rec["per_seed"]
        if not (isinstance(seeds, dict) and seeds and all(isinstance(v, int | float) and not isinstance(v, bool)
                                                          and 0 <= v <= 1 for v in seeds.values())):
            raise EqrlError(path, "per_seed: expected an object of training seed -> success in [0, 1], not empty")
        if not (isinstance(rec["episodes"], int) and rec["episodes"] >= 1):
            raise EqrlError(path, f"episodes: expected an integer >= 1, got {rec['episodes']!r}")
        k0, c0 = (bases or {}).get(str(rec["task"]), (k0, c0))
        if (rec["k0"], rec["c0"]) != (k0, c0):
            raise EqrlError(path, f"DSRL ran at (K0, C0) = ({rec['k0']}, {rec['c0']}); expected ({k0}, {c0})")
        return str(rec["task"]), str(rec["sampler"]), {"per_seed": {str(m): float(v) for m, v in seeds.items()},
                                                       "episodes": rec["episodes"], "report": str(rec["report"])}
    summary = read_json_object(path / "summary.json", "an eval summary ('eqrl eval --out')")
    k0, c0 = (bases or {}).get(str(summary.get("task")), (k0, c0))
    if (summary.get("info") or {}).get("interrupted") or summary.get("episodes_finished", summary.get("episodes")) != \
            summary.get("episodes"):
        raise EqrlError(path, f"an interrupted eval ({summary.get('episodes_finished')} of {summary.get('episodes')} "
                              "episodes); run it to the end before judging the ceiling")
    ms = {m: v for m, v in summary.get("methods", {}).items() if m.startswith("dsrl")}
    if not ms:
        raise EqrlError(path, "has no method named dsrl*; expected DSRL adaptors evaluated at (K0, C0), one per seed")
    for m, v in ms.items():
        if (v.get("mean_K"), v.get("mean_C")) != (float(k0), float(c0)):
            raise EqrlError(path, f"{m} ran at (K, C) = ({v.get('mean_K')}, {v.get('mean_C')}); expected DSRL at "
                                  f"(K0, C0) = ({k0}, {c0})")
    per_seed = {m: float(v["success"]) for m, v in ms.items()}
    return str(summary["task"]), Path(str(summary["sampler"])).name, {
        "per_seed": per_seed, "episodes": int(summary["episodes"]), "report": str(path)}


def dsrl_record(path: Path, k0: int, c0: int, bases: dict[str, tuple[int, int]] | None = None) -> tuple[str, dict]:
    """(file name, record) of a DSRL eval that :func:`read_dsrl` reads back: its task, sampler, base, per-seed success
    and episodes, and the folder it came from, so that the testbed report recomputes from the report folder alone."""
    task, sampler, entry = read_dsrl(path, k0, c0, bases)
    base = (bases or {}).get(task, (k0, c0))
    short = sampler.rsplit(f"{task}-", 1)[-1]  # reach-wall-...-v3-full -> full (the table's label)
    return f"{DSRL_RECORD}-{task}-{short}.json", {"task": task, "sampler": sampler, "k0": base[0], "c0": base[1], **entry}


def criterion_ceiling(entry: dict | None) -> dict:
    """DSRL at (K0, C0), the mean over its training seeds, lies in [0.30, 0.90]: the task is below the ceiling, so a
    gain over it can show (``measured: False`` without a DSRL eval)."""
    if entry is None:
        return {"measured": False, "pass": False}
    v = float(sum(entry["per_seed"].values()) / len(entry["per_seed"]))
    return {"measured": True, "value": v, "pass": BELOW_CEILING[0] <= v <= BELOW_CEILING[1], **entry}


def judge_tables(tables: list[Path], k0: int, c0: int, headroom: list[Path] = (), dsrl: list[Path] = (),
                 bases: dict[str, tuple[int, int]] | None = None) -> dict:
    """``{"tasks": {TASK: {SAMPLER: {"table": path, "k0", "c0", "criteria", "pass", "pass_e"}}}}`` over the given
    tables; ``pass`` is (a)-(d), ``pass_e`` (a)-(e) (criterion (e) from the ``headroom`` report of that task and
    sampler, unmeasured without one). Every table is judged at (k0, c0), a task of ``bases`` at its own (K0, C0)
    (ALOHA: the paper's (10, 50)); a DSRL eval of such a task must have run at that base.

    The sampler's name is the table's ``label`` (``eqrl eval --label``), else its ``sampler`` folder name; a headroom
    report's sampler is its ``label`` too (the sampler folder's name, e.g. ``push-wall-strict-v3-full``), matched on the
    folder name's last part (``full``) as well.
    """
    from eqrl_offline.analysis.headroom import read_headroom

    rooms = {}
    for h in headroom:
        d = read_headroom(h)
        label = str(d.get("label"))  # the sampler folder's name, e.g. push-wall-strict-v3-full
        for key in {(d["task"], label), (d["task"], label.removeprefix(d["task"]).removeprefix("-"))}:
            if key in rooms:
                raise EqrlError(h, f"is a second headroom report of {key[0]} / {key[1]} (the first: {rooms[key][1]})")
            rooms[key] = (d, str(h))
    bases = dict(bases or {})
    docs = {path: read_table(path) for path in tables}
    judged = {doc["task"] for doc in docs.values()}
    for task in sorted(set(bases) - judged):
        raise EqrlError("--task-preset", f"{task!r} is the task of none of the tables; their tasks: {', '.join(sorted(judged))}")
    for task in judged:
        bases.setdefault(task, (k0, c0))
    ceilings = {}
    from_folder = set()
    for d in sorted(dsrl, key=lambda p: Path(p).is_file()):  # folders first: a folder replaces a record of its task
        task, folder, entry = read_dsrl(d, k0, c0, bases)
        if Path(d).is_dir():
            from_folder.add((task, folder))
        elif (task, folder) in from_folder:
            continue
        if (task, folder) in ceilings:
            raise EqrlError(d, f"is a second DSRL eval of {task} / {folder} (the first: {ceilings[(task, folder)]['report']})")
        ceilings[(task, folder.removeprefix(task).removeprefix("-"))] = entry
        ceilings[(task, folder)] = entry
        if f"{task}-" in folder:  # e.g. aloha-insertion-full -> full, the table's label
            ceilings[(task, folder.rsplit(f"{task}-", 1)[-1])] = entry
    tasks: dict[str, dict] = {}
    for path, doc in docs.items():
        sampler = doc.get("label") or Path(str(doc.get("sampler", "base"))).name
        row = judge_table(doc["cells"], *bases[doc["task"]], str(path))
        room, where = rooms.get((doc["task"], sampler), (None, None))
        row["criteria"]["e"] = criterion_e(room, where)
        row["pass_e"] = row["pass"] and row["criteria"]["e"]["pass"]
        row["criteria"]["dsrl"] = criterion_ceiling(ceilings.get((doc["task"], sampler)))
        row["headline"] = row["pass_e"] and row["criteria"]["dsrl"]["pass"]
        tasks.setdefault(doc["task"], {})[sampler] = {"table": str(path), **row}
    return {"k0": k0, "c0": c0, "thresholds": {"a": MIN_BASE_SUCCESS, "b": MIN_FEW_STEP_DROP, "c": MAX_GAP_TO_BEST_K,
                                                "d": MIN_C_SPREAD, "e": MIN_HEADROOM, "dsrl": list(BELOW_CEILING)},
            "tasks": tasks}


def passing_tasks(doc: dict, through: str = "d") -> list[str]:
    """Tasks with at least one sampler that passes (a)-(d) (``through="e"``: (a)-(e); ``"headline"``: (a)-(e) with
    DSRL at (K0, C0) below the ceiling)."""
    key = {"e": "pass_e", "headline": "headline"}.get(through, "pass")
    return [t for t, rows in doc["tasks"].items() if any(r.get(key, False) for r in rows.values())]
