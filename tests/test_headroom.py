"""Criterion (e): the privileged phase schedule, its calibration pick against the best uniform cell at no more NFE,
the held-out test, and the testbed report's (e) column; every bad input one line through the CLI."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from eqrl_cli.main import app
from eqrl_offline.analysis.headroom import (
    best_uniform_at,
    criterion_e,
    criterion_e_hull,
    headroom_pick,
    held_out_methods,
    uniform_hull_at,
)
from eqrl_offline.eqrl.privileged import PhaseSchedule
from eqrl_offline.errors import EqrlError
from eqrl_offline.sim.methods import bind_task, build_scheduler, parse_method
from eqrl_offline.sim.strategies import phase_rule

ROOT = Path(__file__).resolve().parents[1]
REACH = ROOT / "models" / "reach-wall-strict-v3-full"


def row(name, succ, n, nfe):
    return {"method": name, "episodes": n, "successes": succ, "success": succ / n, "rel_nfe": nfe}


def summary(folder: Path, methods: dict, seeds, task="push-wall-strict-v3", sampler="models/push-wall-strict-v3-full"):
    """An eval summary.json as 'eqrl eval --out' writes it: methods name -> (successes, episodes, rel_nfe)."""
    folder.mkdir(parents=True)
    doc = {"task": task, "sampler": sampler, "eval_seeds": [seeds[0] // 10_000 % 100], "env_seeds": list(seeds),
           "methods": {n: {"episodes": e, "success": s / e, "rel_nfe": f, "mean_K": 1.0, "mean_C": 10.0}
                       for n, (s, e, f) in methods.items()}}
    (folder / "summary.json").write_text(json.dumps(doc))
    return folder


def test_best_uniform_cell_is_the_best_at_no_more_nfe_and_the_pick_maximises_the_margin():
    uniform = [row("fixed:2,20", 28, 40, 0.10), row("fixed:3,20", 32, 40, 0.15), row("fixed:5,20", 36, 40, 0.25)]
    assert best_uniform_at(uniform, 0.149)["method"] == "fixed:2,20"
    assert best_uniform_at(uniform, 0.15)["method"] == "fixed:3,20"  # at equal NFE the cell counts
    assert best_uniform_at(uniform, 0.05) is None
    phase = [row("phase:5,10,1,20:shadow", 38, 40, 0.16),  # margin over (3, 20): 0.95 - 0.80 = +0.15
             row("phase:10,10,1,20:shadow", 39, 40, 0.30),  # dearer than every cell: the frontier is unknown there
             row("phase:2,20,1,40:shadow", 20, 40, 0.04)]  # cheaper than every cell: no rival, not eligible
    pick = headroom_pick(uniform, phase)
    assert (pick["phase"], pick["uniform"]) == ("phase:5,10,1,20:shadow", "fixed:3,20")
    assert pick["margin"] == pytest.approx(0.15) and [r["method"] for r in pick["candidates"]] == [pick["phase"]]
    # against the hull at 0.16: 0.9 (3, 20) + 0.1 (5, 20) = 0.81, so the margin to the hull is +0.14
    assert pick["hull"]["success"] == pytest.approx(0.9 * 0.8 + 0.1 * 0.9) and pick["margin_hull"] == pytest.approx(0.14)
    assert held_out_methods(pick) == ["phase:5,10,1,20:shadow", "fixed:2,20", "fixed:3,20", "fixed:5,20"]
    with pytest.raises(EqrlError, match="within the uniform cells. NFE range"):
        headroom_pick(uniform, [phase[2]])


def test_the_hull_is_the_best_coin_between_two_cells_and_a_grid_gap_is_no_headroom():
    uniform = [row("fixed:3,40", 35, 40, 0.075), row("fixed:3,20", 38, 40, 0.15), row("fixed:1,5", 39, 40, 0.20)]
    h = uniform_hull_at(uniform, 0.1125)  # halfway between (3, 40) and (3, 20)
    assert (h["lower"], h["upper"], h["weight"]) == ("fixed:3,40", "fixed:3,20", pytest.approx(0.5))
    assert h["success"] == pytest.approx(0.5 * 35 / 40 + 0.5 * 38 / 40)
    assert uniform_hull_at(uniform, 0.3)["lower"] == "fixed:1,5" and uniform_hull_at(uniform, 0.05) is None
    # a schedule just under (3, 20)'s NFE beats (3, 40) by 0.1 but not the hull: a gap in the grid, not headroom
    gap = [row("phase:3,10,2,20:shadow", 39, 40, 0.149)]
    pick = headroom_pick(uniform, gap)
    assert pick["margin"] == pytest.approx(0.1) and pick["margin_hull"] == pytest.approx(0.975 - 0.9493, abs=1e-3)
    held = criterion_e_hull(row("p", 98, 100, 0.149), row("lo", 81, 100, 0.075), row("hi", 96, 100, 0.150))
    assert held["weight"] == pytest.approx(1 / 75) and held["hull_success"] == pytest.approx(0.958, abs=1e-3)
    assert not held["pass"] and held["p"] > 0.05
    real = criterion_e_hull(row("p", 97, 100, 0.11), row("lo", 70, 100, 0.10), row("hi", 80, 100, 0.15))
    assert real["pass"] and real["value"] == pytest.approx(0.97 - (0.8 * 0.70 + 0.2 * 0.80))


def test_criterion_e_needs_the_size_the_test_the_episodes_and_no_more_nfe_for_the_cell():
    assert criterion_e(row("p", 95, 100, 0.16), row("u", 80, 100, 0.15))["pass"]  # +0.15, p ~ 0.002
    small = criterion_e(row("p", 88, 100, 0.16), row("u", 80, 100, 0.15))
    assert small["value"] == pytest.approx(0.08) and not small["pass"]
    noisy = criterion_e(row("p", 19, 20, 0.16), row("u", 16, 20, 0.15))  # +0.15 but 20 episodes, p ~ 0.34
    assert not noisy["enough_episodes"] and not noisy["pass"]
    dear = criterion_e(row("p", 95, 100, 0.14), row("u", 80, 100, 0.15))  # the cell spends more than the schedule
    assert not dear["nfe_ok"] and not dear["pass"]


def test_phase_schedule_spends_the_critical_cell_only_in_the_critical_phase():
    class Lat:
        def gaussian_latent(self, rng, b):
            return rng.standard_normal((b, 3)).astype(np.float32)

        def zero_latent(self, b):
            return np.zeros((b, 3), np.float32)

    s = PhaseSchedule((5, 10), (1, 40), lambda o: o[:, 0] > 0.5, latent="zero", sampler=Lat())
    d = s.decide(np.array([[0.9, 0.0], [0.1, 0.0], [0.7, 1.0]]), np.random.default_rng(0))
    assert d.K.tolist() == [5, 1, 5] and d.C.tolist() == [10, 40, 10] and d.s.tolist() == [1.0, 0.0, 1.0]
    assert not d.w.any()


def test_the_wall_rules_read_the_carried_point():
    obs = np.zeros((4, 39))
    obs[:, 0:3] = [[0.10, 0.70, 0.1], [0.10, 0.50, 0.1], [0.30, 0.70, 0.1], [0.10, 0.90, 0.1]]
    band, shadow = phase_rule("reach-wall-strict-v3", "band"), phase_rule("reach-wall-strict-v3", "shadow")
    assert band(obs).tolist() == [True, False, True, False]  # in y in [0.62, 0.82]
    assert shadow(obs).tolist() == [True, False, False, False]  # and in front of the wall's x span
    push = np.zeros((2, 39))
    push[:, 4:7] = [0.10, 0.65, 0.02]  # the puck in front of the wall; the hand on it, then 15 cm above it
    push[:, 0:3] = [[0.10, 0.65, 0.05], [0.10, 0.65, 0.17]]
    assert phase_rule("push-wall-strict-v3", "shadow")(push).tolist() == [True, False]
    with pytest.raises(EqrlError, match="needs a wall task"):
        phase_rule("peg-insert-side-v3")


def test_phase_method_parses_binds_its_task_and_refuses_bad_text():
    m = parse_method("phase-zero:5,10,1,40:shadow")
    assert (m.K, m.C, m.latent, m.phase) == (5, 10, "zero", (5, 10, 1, 40, "shadow", None))
    assert parse_method("phase:3,10,2,20").phase[4] == "band"
    with pytest.raises(EqrlError, match="needs the task"):
        build_scheduler(m, None)
    (bound,) = bind_task([m], "reach-wall-strict-v3")
    assert bound.phase[5] == "reach-wall-strict-v3"
    for bad in ("phase:5,10,1", "phase:5,10,1,0", "phase:5,10,1,40:corner", "phase:a,b,c,d"):
        with pytest.raises(EqrlError, match="KA,CA,KB,CB"):
            parse_method(bad)
    with pytest.raises(EqrlError, match="needs a wall task"):
        bind_task([m], "peg-insert-side-v3")


def test_report_headroom_through_the_cli(tmp_path):
    cal = summary(tmp_path / "cal", {"fixed:2,20": (28, 40, 0.10), "fixed:3,20": (32, 40, 0.15),
                                     "fixed:5,20": (33, 40, 0.25), "phase:5,10,1,20:shadow": (38, 40, 0.16)},
                  range(1_070_000, 1_070_040))
    calz = summary(tmp_path / "calz", {"fixed-zero:3,20": (30, 30, 0.15), "fixed-zero:5,20": (30, 30, 0.25),
                                       "phase-zero:5,10,1,20:shadow": (29, 30, 0.17),
                                       "phase-zero:10,10,1,20:shadow": (30, 30, 0.3)},  # dearer than every cell: out
                   range(1_070_000, 1_070_030))
    run = CliRunner().invoke
    r = run(app, ["report", "headroom", str(cal), str(calz), "--picks"])
    assert r.exit_code == 0, r.output
    # the pick, every cell at no more NFE, the cheapest cell above (and the hull's upper cell)
    assert r.output.split() == ["phase:5,10,1,20:shadow", "fixed:2,20", "fixed:3,20", "fixed:5,20",
                                "phase-zero:5,10,1,20:shadow", "fixed-zero:3,20", "fixed-zero:5,20"]
    held = summary(tmp_path / "held", {"phase:5,10,1,20:shadow": (95, 100, 0.158), "fixed:3,20": (78, 100, 0.15),
                                       "fixed:2,20": (60, 100, 0.10), "phase-zero:5,10,1,20:shadow": (96, 100, 0.17),
                                       "fixed-zero:3,20": (97, 100, 0.15), "fixed-zero:5,20": (98, 100, 0.25)},
                   range(1_080_000, 1_080_100))
    more = summary(tmp_path / "more", {"fixed:5,20": (80, 100, 0.25)}, range(1_080_000, 1_080_100))  # the hull's upper cell
    rep = tmp_path / "rep"
    r = run(app, ["report", "headroom", str(cal), str(calz), "--held-out", str(held), "--held-out", str(more), "--name",
                  "push-wall-strict", "--report-dir", str(rep)])
    assert r.exit_code == 0, r.output
    doc = json.loads((rep / "headroom-push-wall-strict.json").read_text())
    g, z = doc["latents"]["gaussian"]["held_out"], doc["latents"]["zero"]["held_out"]
    assert g["criterion"]["pass"] and g["phase"]["successes"] == 95 and g["uniform"]["successes"] == 78
    assert g["criterion_single"]["rivals"] == 2 and g["criterion_single"]["rival"] == "fixed:3,20"  # the hardest
    assert g["criterion_hull"]["pass"] and g["hull_upper"]["method"] == "fixed:5,20"
    assert doc["thresholds"]["alpha_per_latent"] == pytest.approx(0.025) and doc["criterion"]["latent"] == "gaussian"
    assert not z["criterion"]["pass"] and doc["criterion"]["pass"]  # (e) passes when either latent passes
    assert "**passes**" in (rep / "headroom-push-wall-strict.md").read_text()
    # across latents: the gaussian pick (0.95 at 0.158) against w = 0's cells, (3, 20) 0.97 at 0.15 and (5, 20) 0.98
    across = doc["across_latents"]["gaussian"]
    assert (across["lower"], across["upper"]) == ("fixed-zero:3,20", "fixed-zero:5,20") and across["value"] < 0
    assert "## Against the uniform cells of both latents" in (rep / "headroom-push-wall-strict.md").read_text()
    # the testbed report takes (e) from it, for the matching task and sampler only
    tab = tmp_path / "base-schedule-push-wall-strict-full.json"
    cells = [{"K": k, "C": c, "success": 0.6 if (k, c) == (10, 40) else 0.9 if k >= 3 else 0.3, "episodes": 50}
             for k in (1, 2, 3, 5, 10, 15) for c in (5, 10, 20, 40) if k == 10 or c == 20]  # passes (a)-(d)
    tab.write_text(json.dumps({"task": "push-wall-strict-v3", "label": "full", "cells": cells}))
    other = tmp_path / "base-schedule-push-wall-strict-tiled.json"
    other.write_text(json.dumps({"task": "push-wall-strict-v3", "label": "tiled", "cells": cells}))
    r = run(app, ["report", "testbed", str(tab), str(other), "--headroom", str(rep / "headroom-push-wall-strict.json"),
                  "--report-dir", str(tmp_path / "tb")])
    assert r.exit_code == 0, r.output
    tb = json.loads((tmp_path / "tb" / "testbed.json").read_text())["tasks"]["push-wall-strict-v3"]
    assert tb["full"]["criteria"]["e"]["measured"] and tb["full"]["pass_e"]
    assert tb["tiled"]["criteria"]["e"] == {"measured": False, "pass": False} and not tb["tiled"]["pass_e"]
    # bad input: one line, exit 2
    for args, msg in ((["report", "headroom", str(cal)], "needs --held-out"),
                      (["report", "headroom", str(cal), "--held-out", str(cal), "--name", "x"], "shares 40 env seed"),
                      (["report", "headroom", str(tmp_path / "nope"), "--picks"], "no such eval folder"),
                      (["report", "headroom", str(cal), str(cal), "--picks"], "in two calibration runs"),
                      (["report", "headroom", str(cal), "--held-out", str(calz), "--name", "x/y"], "file-name label"),
                      (["report", "testbed", str(tab), "--headroom", str(cal / "summary.json")], "not a headroom report")):
        r = run(app, args)
        assert r.exit_code == 2 and msg in r.output and len(r.output.strip().splitlines()) == 1, (args, r.output)
    # held-out run without the picks
    bare = summary(tmp_path / "bare", {"fixed:3,20": (70, 100, 0.15)}, range(1_090_000, 1_090_100))
    r = run(app, ["report", "headroom", str(cal), "--held-out", str(bare), "--name", "x"])
    assert r.exit_code == 2 and "has no method phase:5,10,1,20:shadow, fixed:2,20, fixed:5,20" in r.output


def test_a_phase_method_runs_in_eval_and_spends_where_its_rule_says(tmp_path):
    import polars as pl

    r = CliRunner().invoke(app, ["eval", "--sim", "metaworld:reach-wall-strict", "--sampler", str(REACH), "--out",
                                 str(tmp_path / "ev"), "--method", "phase-zero:5,10,1,20:shadow", "--episodes", "2",
                                 "--max-steps", "60", "--reference", "none"])
    assert r.exit_code == 0, r.output
    q = pl.read_parquet(tmp_path / "ev" / "queries.parquet")
    hard = q.filter(pl.col("s") == 1.0)
    assert hard.height and set(hard["K"]) == {5} and set(hard["C"]) == {10}
    free = q.filter(pl.col("s") == 0.0)
    assert free.height and set(free["K"]) == {1} and set(free["C"]) == {20}
    r = CliRunner().invoke(app, ["eval", "--sim", "metaworld:peg-insert-side", "--sampler", str(REACH), "--out",
                                 str(tmp_path / "ev2"), "--method", "phase:5,10,1,20", "--episodes", "1"])
    assert r.exit_code == 2 and "needs a wall task" in r.output


def test_harder_wall_variants_are_named_tasks_with_their_own_route_and_start():
    from eqrl_offline.sim.metaworld_env import make_metaworld, reset_seeded
    from eqrl_offline.sim.strategies import route_clearance
    from eqrl_offline.sim.tasks import base_task, task_variant

    assert task_variant("reach-wall-strict-v3") == ("", {}) and base_task("reach-wall-strict-v3") == "reach-wall-v3"
    assert task_variant("reach-wall-far-tight-strict-v3")[0] == "far-tight"
    assert base_task("reach-wall-far-tight-strict-v3") == base_task("reach-wall-tight-strict-v3") == "reach-wall-v3"
    assert route_clearance("reach-wall-tight-strict-v3") == (0.03, 0.045)
    assert route_clearance("reach-wall-strict-v3")[1] == pytest.approx(0.07)
    # the band of the privileged rule moves with the branch point: 2.5 cm later on the tight route
    obs = np.zeros((1, 39))
    obs[0, 0:3] = [0.1, 0.63, 0.1]
    assert phase_rule("reach-wall-strict-v3")(obs).tolist() == [True]
    assert phase_rule("reach-wall-tight-strict-v3")(obs).tolist() == [False]
    env = make_metaworld("reach-wall-far-strict-v3")
    try:
        assert reset_seeded(env, 1_000_000)[1] == pytest.approx(0.45, abs=0.02)  # the hand starts 15 cm further back
    finally:
        env.close()
    with pytest.raises(EqrlError, match="reach-wall only"):
        make_metaworld("push-wall-tight-strict-v3")
    env = make_metaworld("push-wall-noisy-strict-v3")  # actuation noise alone fits every wall task
    try:
        assert type(env).__name__ == "ActuationNoise" and env.std == pytest.approx(0.1)
    finally:
        env.close()


def test_the_noisy_variants_perturb_every_action_the_same_way_for_the_same_seed():
    from eqrl_offline.sim.metaworld_env import ActuationNoise, make_metaworld, reset_seeded
    from eqrl_offline.sim.tasks import task_variant

    assert task_variant("reach-wall-far-tight-noisy-strict-v3") == (
        "far-tight-noisy", {"branch_back": 0.045, "hand_init_y": 0.45, "act_noise": 0.1})
    assert task_variant("reach-wall-noisy-strict-v3")[1] == {"act_noise": 0.1}

    def roll(task: str, seed: int) -> np.ndarray:
        env = make_metaworld(task)
        try:
            reset_seeded(env, seed)
            return np.stack([env.step(np.array([0.5, 0.5, 0.0, 0.0]))[0][:3] for _ in range(8)])
        finally:
            env.close()

    env = make_metaworld("reach-wall-noisy-strict-v3")
    assert isinstance(env, ActuationNoise) and env.std == 0.1
    env.close()
    a, b, c = roll("reach-wall-noisy-strict-v3", 5), roll("reach-wall-noisy-strict-v3", 5), roll("reach-wall-noisy-strict-v3", 6)
    clean = roll("reach-wall-strict-v3", 5)
    assert np.array_equal(a, b)  # the episode's noise comes from its env seed: it repeats exactly
    assert not np.allclose(a, clean, atol=1e-4) and not np.allclose(a - a[0], c - c[0], atol=1e-4)
    # the hand drifts off the commanded path by millimetres, not centimetres, in 8 steps
    assert 1e-4 < np.abs((a - a[0]) - (clean - clean[0])).max() < 0.02


def test_picking_on_calibration_then_testing_held_out_keeps_the_false_positive_rate_below_alpha():
    """Under no headroom (every privileged candidate as good as the uniform hull at its NFE, one of them 0.05
    better), 20 candidates picked on 40 calibration episodes and judged on 100 held-out episodes pass (e) in at most
    α of 400 simulated tasks; with a true +0.2 schedule among them, (e) passes most of the time."""
    from eqrl_offline.analysis.headroom import held_out_entry, uniform_hull_at

    rng = np.random.default_rng(0)
    cells = {"fixed:1,40": (0.025, 0.05), "fixed:2,40": (0.05, 0.4), "fixed:3,40": (0.075, 0.6), "fixed:2,20": (0.10, 0.55),
             "fixed:5,40": (0.125, 0.7), "fixed:3,20": (0.15, 0.75), "fixed:2,10": (0.2, 0.8), "fixed:5,20": (0.25, 0.85)}
    truth = [{"method": m, "rel_nfe": f, "success": s, "episodes": 1, "successes": s} for m, (f, s) in cells.items()]

    def draw(p, n):
        k = int(rng.binomial(n, p))
        return k, n

    def trial(effect: float) -> bool:
        nfes = rng.uniform(0.06, 0.24, 20)
        true_p = {f"phase:{i},10,1,20:shadow": (f, uniform_hull_at(truth, f)["success"] + (effect if i == 0 else 0.0))
                  for i, f in enumerate(nfes)}
        everything = {**cells, **true_p}
        cal = {m: (*draw(min(p, 1.0), 40), f) for m, (f, p) in everything.items()}
        uniform = [row(m, s, n, f) for m, (s, n, f) in cal.items() if m.startswith("fixed:")]
        phase = [row(m, s, n, f) for m, (s, n, f) in cal.items() if m.startswith("phase:")]
        pick = headroom_pick(uniform, phase)
        held = {"methods": {m: {"episodes": n, "success": s / n, "rel_nfe": f}
                            for m, (f, p) in everything.items() for s, n in [draw(min(p, 1.0), 100)]},
                "eval_seeds": [8]}
        return held_out_entry(pick, held, [], 0.05)["criterion"]["pass"]

    null = [trial(0.05) for _ in range(400)]  # below the 0.10 the criterion asks for
    real = [trial(0.2) for _ in range(100)]
    print(f"pass rate: {np.mean(null):.3f} at +0.05, {np.mean(real):.2f} at +0.20")
    assert np.mean(null) <= 0.05
    assert np.mean(real) >= 0.5
