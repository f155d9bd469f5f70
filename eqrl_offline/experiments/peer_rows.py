"""The training-free peers as paper-table rows at EQRL's closed-loop NFE (``paper_table --peers``).

A user who does not want to train anything tunes a peer's knob instead. Each peer family has a grid of settings
(``PEER_GRID``; ``classifier-steps`` also needs the task's scores table, to fit its classifier with
``eqrl train-classifier --label-rule best``). Per task:

1. calibration: every setting runs once on an eval seed that no row is scored on (index max(seeds) + 1,
   ``calib_episodes`` episodes);
2. the pick: per family, the setting of best calibration success among those whose calibration Rel. NFE is at most
   EQRL's closed-loop NFE (ties: the cheaper one), i.e. the knob a user would tune to EQRL's compute; when no setting
   fits, the cheapest one, and the row says it is over;
3. the row: the picked setting on the held-out episodes of every seed, like the other rows, with the same
   significance tests against EQRL (``significance.add_significance``).

NFE counts every sample a method draws: BID's and AAC's N chunks cost N × K (``sim/elastic_loop.py``).
"""

from __future__ import annotations

from pathlib import Path

from eqrl_offline.experiments.eval_runs import eqrl_cmd, evaluate_all, seed_row
from eqrl_offline.experiments.runner import Dispatcher

# settings spanning Rel. NFE ~0.1-0.5 on the wall testbed (K/C, and N·K/C for the multi-sample peers)
PEER_GRID = {
    "bid": ["bid:2,2,20", "bid:2,3,40", "bid:2,5,40", "bid:2,3,20", "bid:3,2,20"],
    "aac": ["aac:2,3,0.01", "aac:2,3,0.03", "aac:2,3,0.1", "aac:2,3,0.3", "aac:2,5,0.1", "aac:2,5,0.3"],
    "dvac": ["dvac:10,3,0.001", "dvac:10,3,0.003", "dvac:5,3,0.001", "dvac:5,3,0.003", "dvac:5,3,0.01",
             "dvac:3,2,0.003", "dvac:3,2,0.01"],
    "classifier-steps": ["classifier-steps:0.5", "classifier-steps:0.75", "classifier-steps:0.9", "classifier-steps:0.99"],
}
PEERS = tuple(PEER_GRID)


def classifier_cmd(store: str, scores: str, out: Path) -> list[str]:
    return eqrl_cmd("train-classifier", store, "--scores", scores, "--label-rule", "best", "--seed", "0", "--out", str(out),
                    "--force")


def grid_methods(classifier: Path | None) -> dict[str, str | None]:
    """Eval ``--method`` entries (name -> value or None) of every setting; classifier-steps only with a classifier."""
    out: dict[str, str | None] = {}
    for family, settings in PEER_GRID.items():
        for s in settings:
            if family == "classifier-steps":
                if classifier is not None:
                    out[s] = str(classifier)  # classifier-steps:Q=DIR
            else:
                out[s] = None
    return out


def pick(calibration: dict[str, dict], max_nfe: float) -> dict[str, dict]:
    """Per family, the setting of best calibration success at Rel. NFE ≤ ``max_nfe`` (ties: the cheaper), else the
    cheapest: ``{family: {"method", "fits_nfe", "calibration": [{method, success, rel_nfe}]}}``."""
    out = {}
    for family in PEERS:
        tried = [{"method": m, "success": r["success"], "rel_nfe": r["rel_nfe"]} for m, r in calibration.items()
                 if m in PEER_GRID[family]]
        if not tried:
            continue
        fits = [t for t in tried if t["rel_nfe"] <= max_nfe + 1e-9]
        best = (max(fits, key=lambda t: (t["success"], -t["rel_nfe"])) if fits
                else min(tried, key=lambda t: t["rel_nfe"]))
        out[family] = {"method": best["method"], "fits_nfe": bool(fits), "calibration": tried}
    return out


def peer_rows(task: str, store: str, sampler: str, scores: str | None, seeds: list[int], episodes: int,
              calib_episodes: int, work: Path, max_nfe: float, dispatch: Dispatcher, reuse: bool,
              cell: tuple[int, int] | None = None) -> tuple[dict, dict]:
    """Per-seed rows of the peers (family name -> rows, as ``adaptor_rows`` gives) and the picks; with ``cell`` (the
    proxy-fixed cell) also ``proxy-fixed-zero``: that cell with the latent w = 0 instead of w ~ N(0, I), the constant
    latent an untrained steering actor starts from (its mode), and the cheapest "steering" a user can do."""
    classifier = None
    if scores:
        classifier = work / task / "classifier-best"
        if not (reuse and (classifier / "config.json").is_file()):
            dispatch([classifier_cmd(store, scores, classifier)])
    grid = grid_methods(classifier)
    calib_seed = max(seeds) + 1
    (calib,) = evaluate_all([(task, sampler, grid, calib_episodes, calib_seed, work / task / "peer-calibration")],
                            dispatch, reuse)
    picks = pick(calib, max_nfe)
    for p in picks.values():
        p |= {"calibration_seed": calib_seed, "calibration_episodes": calib_episodes}
    chosen = {p["method"]: grid[p["method"]] for p in picks.values()}
    sdirs = {seed: work / task / f"seed{seed}" for seed in seeds}
    results = evaluate_all([(task, sampler, chosen, episodes, seed, sdirs[seed] / "eval-peers") for seed in seeds],
                           dispatch, reuse)
    per_seed = {family: [seed_row(r[p["method"]], [r[p["method"]]["success"]], []) for r in results]
                for family, p in picks.items()}
    if cell is not None:
        zero = f"fixed-zero:{cell[0]},{cell[1]}"
        res = evaluate_all([(task, sampler, {zero: None}, episodes, seed, sdirs[seed] / "eval-zero") for seed in seeds],
                           dispatch, reuse)
        per_seed["proxy-fixed-zero"] = [seed_row(r[zero], [r[zero]["success"]], []) for r in res]
    return per_seed, picks
