"""The paper table's rows and options: which rows train at which preset, the ``--set`` pairs every training run takes,
the calibration log of the best uniform cell and the privileged schedule, all checked before any run."""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path

METHODS = ("dsrl", "eqrl", "steps-only", "chunks-only", "budget-only")  # trained first, at the preset's (K0, C0)
CELL_METHODS = ("dsrl-proxy-cell", "matched-nfe-dsrl", "dsrl-best-cell")  # DSRL at a cell picked from EQRL's closed-loop NFE
PRESET = {"eqrl": "metaworld", "dsrl-proxy-cell": "dsrl", "matched-nfe-dsrl": "dsrl", "dsrl-best-cell": "dsrl"}


@dataclass(frozen=True)
class TableOptions:
    """What a table runs beyond its defaults: the trained rows (``METHODS`` or a subset holding eqrl and dsrl),
    ``--set`` pairs given to every training run (e.g. an NFE band), the calibration eval log whose uniform cells give
    the best uniform cell at EQRL's NFE (rows ``best-uniform`` and ``dsrl-best-cell``), and a privileged schedule
    (an eval ``phase:`` method, row ``privileged``)."""

    rows: tuple[str, ...] = METHODS
    overrides: tuple[str, ...] = ()
    uniform: Path | None = None
    privileged: str | None = None

    def set_args(self) -> list[str]:
        return [a for kv in self.overrides for a in ("--set", kv)]


def cell_overrides(k: int, c: int) -> list[str]:
    """``--set`` pairs that make DSRL run at (K, C): the cell as (K0, C0), the bounds widened to hold it."""
    from eqrl_offline.eqrl.config import build_config

    cfg = build_config("dsrl")
    pairs = {"k0": k, "c0": c, "k_min": min(cfg.k_min, k), "k_max": max(cfg.k_max, k), "c_min": min(cfg.c_min, c),
             "c_max": max(cfg.c_max, c)}
    return [a for key, v in pairs.items() for a in ("--set", f"{key}={v}")]


DRIVER_KEYS = ("seed", "train_steps", "checkpoint_every", "preset")  # set by train_cmd itself
ROW_KEYS = ("k0", "c0", "elastic_k", "elastic_c", "use_budget", "use_difficulty_prior", "difficulty_weight",
            "matched_nfe")  # what makes a row the row it is (its preset) or a cell row's cell


def check_options(ap: argparse.ArgumentParser, a: argparse.Namespace, seeds: list[int], tasks: list[str]) -> TableOptions:
    """The table's options checked before any run (one line and exit 2 for a bad one): the rows, every ``--set`` pair
    under every preset it will reach (a cell row at the widest cells too), the calibration log (its eval seeds apart
    from the table's), the privileged schedule on every task."""
    from eqrl_offline.eqrl.config import build_config
    from eqrl_offline.errors import EqrlError
    from eqrl_offline.sim.methods import parse_method

    rows = tuple(r for r in a.rows.split(",") if r)
    if not set(rows) <= set(METHODS) or not {"eqrl", "dsrl"} <= set(rows) or len(set(rows)) < len(rows):
        ap.error(f"--rows {a.rows!r}: expected some of {', '.join(METHODS)} once each, eqrl and dsrl among them")
    if len(set(seeds)) < len(seeds):
        ap.error(f"--seeds {a.seeds!r}: expected each seed once")
    for kv in a.overrides:
        key, eq, _ = kv.partition("=")
        if not (key and eq):
            ap.error(f"--set {kv!r}: expected KEY=VALUE")
        if key in DRIVER_KEYS + ROW_KEYS:
            ap.error(f"--set {kv!r}: {key} is set by the table itself (a row's preset, its cell, --steps or --seeds)")
    cells = ((1, 5), (15, 40), (1, 40), (15, 5))  # the corners a DSRL-at-a-cell row may be asked to run
    for preset, extra in [*((PRESET.get(m, m), []) for m in rows), *(("dsrl", cell_overrides(*c)[1::2]) for c in cells)]:
        try:
            build_config(preset, overrides=[*a.overrides, *extra])  # a cell row's cell wins over --set
        except EqrlError as e:
            ap.error(f"--set: {e} (under the {preset} preset)")
    if a.uniform is not None:
        from eqrl_offline.experiments.cells import uniform_cells

        try:
            found = uniform_cells(a.uniform)
        except (OSError, ValueError, KeyError, TypeError, AttributeError):
            ap.error(f"--uniform {a.uniform}: expected an eval folder with a summary.json")
        if not found:
            ap.error(f"--uniform {a.uniform}: expected an eval log with fixed:K,C methods")
        shared = sorted(set(found[0]["eval_seeds"]) & set(seeds))
        if shared:
            ap.error(f"--uniform {a.uniform}: its eval seeds {shared} are among --seeds (eval seed index = training "
                     "seed): the best uniform cell must be picked on episodes no row is scored on")
    if a.privileged is not None:
        try:
            spec = parse_method(a.privileged)
        except EqrlError as e:
            ap.error(f"--privileged {a.privileged!r}: {e}")
        if spec.phase is None or spec.latent != "gaussian":
            ap.error(f"--privileged {a.privileged!r}: expected a phase:KA,CA,KB,CB[:RULE] method (w ~ N(0, I), as the "
                     "uniform cells it is set against)")
        from eqrl_offline.sim.strategies import phase_rule

        for task in tasks:
            try:
                phase_rule(task, spec.phase[4], "--privileged")
            except EqrlError as e:
                ap.error(f"--privileged {a.privileged!r}: {e}")
    return TableOptions(rows, tuple(a.overrides), a.uniform, a.privileged)
