"""Compute sensitivity: the oracle allocator and the signal statistics on hand-made success tables, state restoration
by replay in Meta-World, and ``eqrl sensitivity`` through the CLI (bad inputs, a small real run)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from eqrl_cli.main import app
from eqrl_offline.analysis.sensitivity import best_uniform, oracle, sensitivities, spearman, spearman_test
from eqrl_offline.sim.branching import BRANCHES, branch_cells

ROOT = Path(__file__).resolve().parents[1]
SAMPLER = ROOT / "models" / "reach-wall-strict-v3-full"
CELLS = branch_cells(10, 20, 2, 15, 5, 40)
CELL_LIST = [CELLS[b] for b in BRANCHES]  # k_min (2,20) base (10,20) k_max (15,20) c_min (10,5) c_max (10,40)
BASE = BRANCHES.index("base")


def table(rows: list[dict[str, float]]) -> np.ndarray:
    return np.array([[r.get(b, r.get("all", 0.0)) for b in BRANCHES] for r in rows])


def test_sensitivities_are_the_branch_differences():
    p = table([{"k_min": 0.25, "base": 0.5, "k_max": 1.0, "c_min": 0.75, "c_max": 0.0}])
    s = sensitivities(p, BRANCHES)
    assert s["k"][0] == pytest.approx(0.75) and s["c"][0] == pytest.approx(0.75)
    assert s["k_cut"][0] == pytest.approx(0.25) and s["k_more"][0] == pytest.approx(0.5)


def test_oracle_spends_where_it_pays_and_keeps_the_budget():
    # state 0: only K_max succeeds; state 1: K_min is as good as anything; state 2: indifferent
    p = table([{"k_min": 0.0, "base": 0.0, "k_max": 1.0, "c_min": 0.0, "c_max": 0.0},
               {"all": 1.0}, {"all": 0.5}])
    o = oracle(p, CELL_LIST, budget=0.5, base=BASE)
    assert o["feasible"] and o["nfe"] <= 0.5 + 1e-9
    assert o["success"] == pytest.approx((1.0 + 1.0 + 0.5) / 3)
    assert o["branch_counts"][BRANCHES.index("k_max")] == 1  # the one state where steps pay gets them
    # with a budget no better than base everywhere, the oracle still wins by moving compute, never loses
    assert o["success"] >= p[:, BASE].mean()
    # success cannot fall as the budget grows
    succ = [oracle(p, CELL_LIST, budget=b, base=BASE)["success"] for b in (0.1, 0.25, 0.5, 1.0, 2.0)]
    assert succ == sorted(succ)


def test_oracle_with_nothing_to_gain_stays_at_base():
    p = table([{"all": 0.7}] * 4)
    o = oracle(p, CELL_LIST, budget=0.5, base=BASE)
    assert o["branch_counts"][BASE] == 4 and o["success"] == pytest.approx(0.7) and o["nfe"] == pytest.approx(0.5)


def test_oracle_refuses_a_non_positive_budget():
    from eqrl_offline.errors import EqrlError

    with pytest.raises(EqrlError, match="must be > 0"):
        oracle(table([{"all": 1.0}]), CELL_LIST, budget=0.0, base=BASE)


def test_best_uniform_is_the_best_single_branch_within_the_budget():
    p = table([{"k_min": 0.2, "base": 0.9, "k_max": 1.0, "c_min": 1.0, "c_max": 0.8}] * 2)
    u = best_uniform(p, CELL_LIST, budget=0.5, names=BRANCHES)
    assert (u["branch"], u["success"]) == ("base", pytest.approx(0.9))  # K_max (0.75) and C_min (2.0) cost too much
    assert best_uniform(p, CELL_LIST, budget=0.01, names=BRANCHES) is None


def test_spearman_is_undefined_on_a_constant_side():
    assert spearman([1, 2, 3, 4], [5, 5, 5, 5]) is None
    rho, p = spearman_test([1, 2, 3, 4, 5], [2, 4, 6, 8, 10])
    assert rho == pytest.approx(1.0) and p < 0.05


def test_replay_restores_the_state_and_branches_do_not_depend_on_workers():
    from eqrl_offline.sim.branching import BranchSpec, base_episodes, branch_rollouts, branch_states
    from eqrl_offline.sim.evaluate import eval_seeds

    spec = BranchSpec("reach-wall-strict-v3", str(SAMPLER), CELLS, 10, 20, rollouts=2, workers=1)
    base = base_episodes(spec, eval_seeds(1, 3))
    states = branch_states(base, per_episode=2)
    assert [s.t for s in states] == [0, 20] and states[1].actions.shape == (20, 4)
    p1 = branch_rollouts(spec, states)  # the replay is checked against the logged observation inside
    assert p1.shape == (2, len(BRANCHES)) and set(np.unique(p1)) <= {0.0, 0.5, 1.0}
    spec.workers = 2
    np.testing.assert_array_equal(branch_rollouts(spec, states), p1)


def test_a_replay_that_does_not_restore_the_state_is_refused():
    from eqrl_offline.errors import EqrlError
    from eqrl_offline.sim.branching import BranchSpec, base_episodes, branch_rollouts, branch_states
    from eqrl_offline.sim.evaluate import eval_seeds

    spec = BranchSpec("reach-wall-strict-v3", str(SAMPLER), CELLS, 10, 20, rollouts=1, workers=1)
    st = branch_states(base_episodes(spec, eval_seeds(1, 3)), per_episode=2)[1:]
    st[0].actions = np.zeros_like(st[0].actions)  # standing still for 20 steps does not reach the logged state
    with pytest.raises(EqrlError, match="did not restore its state"):
        branch_rollouts(spec, st)


@pytest.mark.parametrize("args, flag", [
    (["--base", "10"], "--base"),
    (["--bounds", "2,15,5"], "--bounds"),
    (["--bounds", "12,15,5,40"], "--bounds"),
    (["--bounds", "2,15,5,60"], "--bounds"),  # C_max past the sampler's horizon H = 50
    (["--rollouts", "0"], "--rollouts"),
    (["--per-episode", "0"], "--per-episode"),
    (["--sim", "aloha:transfer-cube"], "--sim"),
    (["--adaptor", "/nonexistent/adaptor"], "--adaptor"),
    (["--name", "a/b"], "--name"),
])
def test_bad_inputs_are_refused_in_one_line_before_any_rollout(tmp_path, args, flag):
    base = ["sensitivity", "--sim", "metaworld:reach-wall-strict-v3", "--sampler", str(SAMPLER),
            "--report-dir", str(tmp_path / "rep")]
    if "--sim" in args:
        base = base[:1] + base[3:]
    r = CliRunner().invoke(app, base + args)
    assert r.exit_code == 2, r.output
    lines = [x for x in r.output.strip().splitlines() if x.strip()]
    assert len(lines) == 1 and flag in lines[0], r.output
    assert not (tmp_path / "rep").exists()


@pytest.mark.slow
def test_sensitivity_cli_writes_the_report_with_an_adaptor(tmp_path):
    """A small real run: a 20-step adaptor on the reach-wall store, 2 base episodes, 2 states each, 2 rollouts."""
    from eqrl_offline.data import ingest

    store = tmp_path / "store"
    ingest(ROOT / "datasets" / "reach-wall-strict-v3", store)
    runner = CliRunner()
    r = runner.invoke(app, ["train-offline", str(store), "--sampler", str(SAMPLER), "--out", str(tmp_path / "ad"),
                            "--steps", "20", "--set", "episodes_per_collection=4", "--set", "checkpoint_every=20"])
    assert r.exit_code == 0, r.output
    r = runner.invoke(app, ["sensitivity", "--sim", "metaworld:reach-wall-strict-v3", "--sampler", str(SAMPLER),
                            "--adaptor", str(tmp_path / "ad"), "--episodes", "2", "--per-episode", "2", "--rollouts", "2",
                            "--workers", "1", "--report-dir", str(tmp_path / "rep")])
    assert r.exit_code == 0, r.output
    doc = json.loads((tmp_path / "rep" / "compute-sensitivity-reach-wall-strict.json").read_text())
    assert doc["states"] == 4 and len(doc["per_state"]) == 4
    assert set(doc["spearman"]) == {"q_std", "s", "eqrl_K", "eqrl_C"}
    assert set(doc["oracle"]) >= {"success", "rel_nfe"} and 0.0 <= doc["oracle"]["success"] <= 1.0
    assert doc["oracle"]["rel_nfe"] <= doc["budget_nfe"] + 1e-9 and doc["budget_nfe"] == pytest.approx(doc["eqrl"]["nfe"])
    assert doc["cells"] == {"k_min": [2, 20], "base": [10, 20], "k_max": [15, 20], "c_min": [10, 5], "c_max": [10, 40]}
    for s in doc["per_state"]:
        assert all(v in (0.0, 0.5, 1.0) for k, v in s.items() if k.startswith("p_"))
    from eqrl_offline.analysis.compute_sensitivity import derive

    again = derive(json.loads(json.dumps(doc)))  # every figure re-derives from the per-state outcomes alone
    assert again["oracle"] == doc["oracle"] and again["spearman"] == doc["spearman"]
    md = (tmp_path / "rep" / "compute-sensitivity-reach-wall-strict.md").read_text()
    assert "oracle" in md and "Spearman" in md


def test_the_cross_fitted_oracle_does_not_profit_from_noise():
    """Every branch is the same coin (p = 0.5): the in-sample oracle picks lucky branches and looks better than
    base; chosen on one half and scored on the other, it is back at 0.5."""
    from eqrl_offline.analysis.sensitivity import oracle_crossfit

    rng = np.random.default_rng(0)
    outcomes = (rng.random((400, len(BRANCHES), 8)) < 0.5).astype(float)
    budget = 10.0  # every branch affordable
    lucky = oracle(outcomes.mean(2), CELL_LIST, budget, BASE)["success"]
    honest = oracle_crossfit(outcomes, CELL_LIST, budget, BASE)["success"]
    assert lucky > 0.6 and abs(honest - 0.5) < 0.03
    # a real effect survives the cross-fit: in half the states only K_max succeeds
    outcomes[:200] = 0.0
    outcomes[:200, BRANCHES.index("k_max")] = 1.0
    assert oracle_crossfit(outcomes, CELL_LIST, budget, BASE)["success"] > 0.7
