"""The testbed (issue 16): multimodal demonstrations whose average fails, and the four criteria on a table."""

from __future__ import annotations

import json

import numpy as np
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from eqrl_cli.main import app
from eqrl_offline.analysis.testbed import criterion_b, criterion_d, judge_table, judge_tables
from eqrl_offline.errors import EqrlError

KS, CS = (1, 2, 3, 5, 10, 15), (5, 10, 20, 40)


def table(success: dict[tuple[int, int], float], default: float = 0.8) -> list[dict]:
    return [{"K": k, "C": c, "success": success.get((k, c), default), "episodes": 50} for k in KS for c in CS]


def paper_regime() -> dict[tuple[int, int], float]:
    """A hand-made table in the paper's regime: success rises with K at C0 = 20, and C = 40 is worse at K0 = 10."""
    s = {(1, 20): 0.10, (2, 20): 0.60, (3, 20): 0.80, (5, 20): 0.86, (10, 20): 0.90, (15, 20): 0.92}
    s.update({(10, 5): 0.84, (10, 10): 0.88, (10, 40): 0.70})
    return s


def test_paper_regime_table_passes_all_four_with_their_values():
    row = judge_table(table(paper_regime()), 10, 20)
    c = row["criteria"]
    assert row["pass"]
    assert c["a"]["value"] == pytest.approx(0.90)
    assert c["b"]["value"] == pytest.approx(0.30)  # 0.90 - max(0.10, 0.60)
    assert c["c"]["value"] == pytest.approx(0.02)  # best K (15) is 0.92
    assert c["d"]["value"] == pytest.approx(0.20)  # 0.90 - 0.70


@pytest.mark.parametrize("cell,value,failing", [
    ((10, 20), 0.65, {"a", "b", "c"}),  # a weak base also shrinks the few-step drop and leaves the best K ahead
    ((2, 20), 0.75, {"b"}),  # two steps nearly as good as ten: a uniform cut wins
    ((15, 20), 0.99, {"c"}),  # K0 well below the best K
    ((10, 40), 0.80, {"d"}),  # C barely matters at K0
])
def test_each_criterion_fails_alone_on_the_cell_that_breaks_it(cell, value, failing):
    s = paper_regime()
    s[cell] = value
    row = judge_table(table(s), 10, 20)
    assert {k for k, v in row["criteria"].items() if not v["pass"]} == failing
    assert not row["pass"]


def test_fewer_steps_better_table_fails_b_and_c():
    """Today's iid-noise regime: K = 2-3 beat K0 = 10."""
    s = {(1, 20): 0.5, (2, 20): 0.9, (3, 20): 0.92, (5, 20): 0.8, (10, 20): 0.75, (15, 20): 0.7}
    row = judge_table(table(s), 10, 20)
    assert not row["criteria"]["b"]["pass"] and not row["criteria"]["c"]["pass"]
    assert row["criteria"]["b"]["value"] == pytest.approx(0.75 - 0.9)


def test_missing_cell_is_named():
    cells = [c for c in table(paper_regime()) if (c["K"], c["C"]) != (2, 20)]
    by = {(c["K"], c["C"]): c for c in cells}
    with pytest.raises(EqrlError, match=r"no cell \(K=2, C=20\)"):
        criterion_b(by, 10, 20)
    with pytest.raises(EqrlError, match="needs at least 2"):
        criterion_d({(10, 20): {"success": 0.9}}, 10, 20)


def test_report_testbed_cli_writes_the_schema(tmp_path):
    paths = []
    for label, s in (("full", paper_regime()), ("tiled", {**paper_regime(), (2, 20): 0.85})):
        p = tmp_path / f"base-schedule-reach-wall-{label}.json"
        p.write_text(json.dumps({"task": "reach-wall-v3", "label": label, "cells": table(s)}))
        paths.append(p)
    r = CliRunner().invoke(app, ["report", "testbed", *map(str, paths), "--report-dir", str(tmp_path / "rep")])
    assert r.exit_code == 0, r.output
    doc = json.loads((tmp_path / "rep/testbed.json").read_text())
    rows = doc["tasks"]["reach-wall-v3"]
    assert rows["full"]["pass"] and not rows["tiled"]["pass"]
    assert rows["full"]["table"] == str(paths[0]) and (rows["full"]["k0"], rows["full"]["c0"]) == (10, 20)
    assert set(rows["tiled"]["criteria"]) == {"a", "b", "c", "d", "e", "dsrl"}
    assert rows["full"]["criteria"]["e"] == {"measured": False, "pass": False} and not rows["full"]["pass_e"]
    assert "1 task(s) pass (a)-(d), 0 (a)-(e), 0 also below the ceiling" in r.output
    md = (tmp_path / "rep/testbed.md").read_text()
    assert "| reach-wall-v3 | full |" in md and "**pass**" in md


def test_report_testbed_refuses_a_non_table_in_one_line(tmp_path):
    bad = tmp_path / "x.json"
    bad.write_text(json.dumps({"cells": []}))
    r = CliRunner().invoke(app, ["report", "testbed", str(bad), "--report-dir", str(tmp_path)])
    assert r.exit_code == 2
    assert "not a fixed-schedule table" in r.output and len(r.output.strip().splitlines()) == 1


def _dsrl_eval(folder, task, successes, cell=(10.0, 20.0)):
    folder.mkdir(parents=True)
    methods = {f"dsrl-s{i}": {"success": s, "mean_K": cell[0], "mean_C": cell[1]} for i, s in enumerate(successes)}
    methods["fixed:10,20"] = {"success": 0.1, "mean_K": 10.0, "mean_C": 20.0}
    (folder / "summary.json").write_text(json.dumps({"task": task, "sampler": f"runs/x/{task}-full", "episodes": 50,
                                                     "methods": methods}))
    return folder


def test_dsrl_at_the_base_cell_tells_whether_a_task_is_below_the_ceiling(tmp_path):
    from eqrl_offline.analysis.testbed import passing_tasks

    t = tmp_path / "base-schedule-a.json"
    t.write_text(json.dumps({"task": "a-v3", "label": "full", "cells": table(paper_regime())}))
    low = _dsrl_eval(tmp_path / "low", "a-v3", [0.5, 0.7, 0.9])
    doc = judge_tables([t], 10, 20, dsrl=[low])
    c = doc["tasks"]["a-v3"]["full"]["criteria"]["dsrl"]
    assert c["measured"] and c["value"] == pytest.approx(0.7) and c["pass"] and c["per_seed"]["dsrl-s2"] == 0.9
    assert not doc["tasks"]["a-v3"]["full"]["headline"]  # below the ceiling, but (e) was not measured
    assert passing_tasks(doc, "headline") == [] and doc["thresholds"]["dsrl"] == [0.3, 0.9]
    high = _dsrl_eval(tmp_path / "high", "a-v3", [1.0, 0.96, 1.0])
    assert not judge_tables([t], 10, 20, dsrl=[high])["tasks"]["a-v3"]["full"]["criteria"]["dsrl"]["pass"]
    other = _dsrl_eval(tmp_path / "other", "a-v3", [0.5], cell=(3.0, 20.0))
    r = CliRunner().invoke(app, ["report", "testbed", str(t), "--dsrl", str(other), "--report-dir", str(tmp_path / "r")])
    assert r.exit_code == 2 and "dsrl-s0 ran at (K, C) = (3.0, 20.0)" in r.output
    twice = _dsrl_eval(tmp_path / "twice", "a-v3", [0.5])
    with pytest.raises(EqrlError, match="second DSRL eval"):
        judge_tables([t], 10, 20, dsrl=[low, twice])
    cut = _dsrl_eval(tmp_path / "cut", "b-v3", [0.5])
    doc_cut = json.loads((cut / "summary.json").read_text())
    (cut / "summary.json").write_text(json.dumps({**doc_cut, "episodes_finished": 20, "info": {"interrupted": True}}))
    with pytest.raises(EqrlError, match="an interrupted eval"):
        judge_tables([t], 10, 20, dsrl=[cut])
    r = CliRunner().invoke(app, ["report", "testbed", str(t), "--dsrl", str(low), "--report-dir", str(tmp_path / "r")])
    assert r.exit_code == 0, r.output
    assert "0.70 (0.50 / 0.70 / 0.90) ✓" in (tmp_path / "r" / "testbed.md").read_text()
    # the report keeps the folder's figures beside it; that record alone gives the same verdict, and a bad one is refused
    rec = tmp_path / "r" / "dsrl-check-a-v3-full.json"
    assert json.loads(rec.read_text())["per_seed"] == {"dsrl-s0": 0.5, "dsrl-s1": 0.7, "dsrl-s2": 0.9}
    again = judge_tables([t], 10, 20, dsrl=[rec])["tasks"]["a-v3"]["full"]["criteria"]["dsrl"]
    assert again == {**c, "report": str(low)}
    both = judge_tables([t], 10, 20, dsrl=[rec, low])["tasks"]["a-v3"]["full"]["criteria"]["dsrl"]  # the same eval twice
    assert both == c
    newer = judge_tables([t], 10, 20, dsrl=[rec, high])["tasks"]["a-v3"]["full"]["criteria"]["dsrl"]  # a folder wins
    assert newer["value"] == pytest.approx(0.9867, abs=1e-4) and newer["report"] == str(high)
    with pytest.raises(EqrlError, match="second DSRL eval"):  # two records of one task and sampler: which one?
        judge_tables([t], 10, 20, dsrl=[rec, rec])
    for bad, needle in (({"per_seed": []}, "per_seed: expected an object"), ({"per_seed": {}}, "per_seed: expected"),
                        ({"per_seed": {"s0": "x"}}, "per_seed: expected"), ({"episodes": "x"}, "episodes: expected")):
        (tmp_path / "bad2.json").write_text(json.dumps({**json.loads(rec.read_text()), **bad}))
        with pytest.raises(EqrlError, match=needle):
            judge_tables([t], 10, 20, dsrl=[tmp_path / "bad2.json"])
    (tmp_path / "bad.json").write_text(json.dumps({"task": "a-v3", "per_seed": {}}))
    r = CliRunner().invoke(app, ["report", "testbed", str(t), "--dsrl", str(tmp_path / "bad.json"), "--report-dir",
                                 str(tmp_path / "r2")])
    assert r.exit_code == 2 and "not a DSRL record: no sampler, k0, c0, episodes, report" in r.output
    assert len(r.output.strip().splitlines()) == 1
    moved = {**json.loads(rec.read_text()), "c0": 40}
    (tmp_path / "moved.json").write_text(json.dumps(moved))
    with pytest.raises(EqrlError, match="DSRL ran at \\(K0, C0\\) = \\(10, 40\\); expected \\(10, 20\\)"):
        judge_tables([t], 10, 20, dsrl=[tmp_path / "moved.json"])


def test_judge_tables_names_samplers_by_label_or_folder(tmp_path):
    p = tmp_path / "t.json"
    p.write_text(json.dumps({"task": "push-wall-v3", "sampler": "models/push-wall-v3-tiled", "cells": table(paper_regime())}))
    assert list(judge_tables([p], 10, 20)["tasks"]["push-wall-v3"]) == ["push-wall-v3-tiled"]


# ---- multimodal recordings ---------------------------------------------------------------------------------------

def _expert_success(task: str, seed: int, policy) -> bool:
    import warnings

    from eqrl_offline.sim.metaworld_env import make_metaworld, reset_seeded

    env = make_metaworld(task)
    obs = reset_seeded(env, seed)
    try:
        for _ in range(300):
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                obs, _, _, trunc, info = env.step(policy(obs))
            if info["success"] > 0.5:
                return True
            if trunc:
                return False
        return False
    finally:
        env.close()


def test_strict_wall_task_fails_and_ends_at_the_first_wall_contact():
    import warnings

    from eqrl_offline.sim.metaworld_env import make_metaworld, reset_seeded

    env = make_metaworld("reach-wall-strict-v3")
    reset_seeded(env, 0)
    for t in range(200):  # straight ahead, low: into the middle of the wall
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            obs, _, _, trunc, info = env.step(np.array([0.1, 1.0, -1.0, 1.0]) if t > 20 else np.array([0.1, 0.0, -1.0, 1.0]))
        if trunc:
            break
    assert trunc and info["wall_contact"] == 1.0 and info["success"] == 0.0
    assert 0.6 < obs[1] < 0.75  # stopped in front of the wall (y 0.74-0.76)
    reset_seeded(env, 0)
    assert not env.touched
    env.close()


@pytest.mark.parametrize("task", ["reach-wall-strict-v3", "push-wall-strict-v3", "pick-place-wall-strict-v3"])
def test_both_wall_sides_succeed_and_their_average_runs_into_the_wall(task):
    """The premise of the testbed: each strategy works, the mean of the two fails."""
    from eqrl_offline.sim.strategies import WallSideExpert

    def expert(mode: int) -> WallSideExpert:
        e = WallSideExpert(task)
        e.start_episode(mode)
        return e

    def average(a: WallSideExpert, b: WallSideExpert):
        return lambda o: np.clip(0.5 * (a.act(o) + b.act(o)), -1, 1)

    for seed in (0, 1):
        assert _expert_success(task, seed, expert(0).act)
        assert _expert_success(task, seed, expert(1).act)
        assert not _expert_success(task, seed, average(expert(0), expert(1)))


def test_record_modes_same_seed_same_data_and_modes_recorded(tmp_path):
    args = ["record", "--sim", "metaworld:reach-wall-strict", "--episodes", "6", "--seed", "3", "--action-noise", "0.03",
            "--modes", "wall-side"]
    r1 = CliRunner().invoke(app, [*args, "--out", str(tmp_path / "a")])
    assert r1.exit_code == 0, r1.output
    r2 = CliRunner().invoke(app, [*args, "--out", str(tmp_path / "b")])
    assert r2.exit_code == 0, r2.output
    cols = ["observation.state", "action"]
    a = pq.read_table(tmp_path / "a/data/chunk-000/file-000.parquet", columns=cols)
    b = pq.read_table(tmp_path / "b/data/chunk-000/file-000.parquet", columns=cols)
    assert a.equals(b)
    meta = json.loads((tmp_path / "a/meta/eqrl_record.json").read_text())
    assert meta["strategy"] == "wall-side" and len(meta["episode_modes"]) == 6
    assert len(meta["episode_waits"]) == 6 and all(0 <= w <= 20 for w in meta["episode_waits"])
    assert set(meta["episode_modes"]) == {"left", "right"}  # both modes drawn in 6 episodes at this seed
    assert meta == json.loads((tmp_path / "b/meta/eqrl_record.json").read_text())
    # the recorded hand goes around the side its mode names: left of the wall's left end, or right of its right end
    acts = a.column("observation.state").to_numpy(zero_copy_only=False)
    ep = pq.read_table(tmp_path / "a/data/chunk-000/file-000.parquet", columns=["episode_index"]).column(0).to_numpy()
    for i, mode in enumerate(meta["episode_modes"]):
        xs = np.stack(acts[ep == i])[:, 0]
        assert (xs.min() < -0.05) if mode == "left" else (xs.max() > 0.25), (i, mode, xs.min(), xs.max())


@pytest.mark.parametrize("args,needle", [
    (["--sim", "metaworld:peg-insert-side", "--modes", "wall-side"], "wall-side needs a task with a wall"),
    (["--sim", "metaworld:reach-wall", "--modes", "zigzag"], "unknown strategy 'zigzag'"),
])
def test_record_bad_modes_one_line_exit_2(tmp_path, args, needle):
    r = CliRunner().invoke(app, ["record", *args, "--episodes", "1", "--out", str(tmp_path / "x")])
    assert r.exit_code == 2
    assert needle in r.output and "--modes" in r.output and len(r.output.strip().splitlines()) == 1
    assert not (tmp_path / "x").exists()


@pytest.mark.slow
def test_record_state_split_round_trips_through_ingest(tmp_path):
    """--state-dims 4: observation.state (hand, gripper) and observation.environment_state (the rest), whose
    concatenation in the store is the simulator's observation, the same rows as an unsplit recording."""
    from eqrl_offline.data import Store

    base = ["record", "--sim", "metaworld:reach-wall-strict", "--episodes", "2", "--seed", "0", "--modes", "wall-side"]
    for name, extra in (("plain", []), ("split", ["--state-dims", "4"])):
        r = CliRunner().invoke(app, [*base, *extra, "--out", str(tmp_path / name)])
        assert r.exit_code == 0, r.output
        r = CliRunner().invoke(app, ["ingest", str(tmp_path / name), "--out", str(tmp_path / f"store-{name}")])
        assert r.exit_code == 0, r.output
    info = json.loads((tmp_path / "split/meta/info.json").read_text())["features"]
    assert info["observation.state"]["shape"] == [4] and info["observation.environment_state"]["shape"] == [35]
    a, b = Store(tmp_path / "store-plain"), Store(tmp_path / "store-split")
    assert b.manifest["obs_parts"] == [["observation.state", 4], ["observation.environment_state", 35]]
    np.testing.assert_array_equal(a.states(), b.states())
    np.testing.assert_array_equal(a.actions(), b.actions())


def test_record_bad_state_dims_one_line_exit_2(tmp_path):
    r = CliRunner().invoke(app, ["record", "--sim", "metaworld:reach-wall", "--episodes", "1", "--state-dims", "39",
                                 "--out", str(tmp_path / "x")])
    assert r.exit_code == 2
    assert "--state-dims" in r.output and "1..38" in r.output and len(r.output.strip().splitlines()) == 1
    assert not (tmp_path / "x").exists()


@pytest.mark.parametrize("args,needle", [
    (["--fixed-grid", "--label", "../up"], "--label: '../up' is not a file-name label"),
    (["--fixed-grid", "--base", "10"], "--base: '10': expected K0,C0"),
    (["--base", "10,20"], "needs --fixed-grid"),
    (["--fixed-grid", "--base", "7,20"], "(7, 20) is not a cell of the grid"),
])
def test_eval_table_options_refused_in_one_line_before_any_work(tiny_flow_sampler, tmp_path, args, needle):
    smp = tiny_flow_sampler(tmp_path / "smp", obs_dim=39, action_dim=4)
    r = CliRunner().invoke(app, ["eval", "--sim", "metaworld:reach-wall-strict", "--sampler", str(smp),
                                 "--out", str(tmp_path / "ev"), *args])
    assert r.exit_code == 2, r.output
    assert needle in r.output and len(r.output.strip().splitlines()) == 1
    assert not (tmp_path / "ev").exists()


def test_cross_grid_keeps_the_row_and_column_through_k0_c0():
    from eqrl_offline.sim.methods import fixed_grid_methods

    cells = {(m.K, m.C) for m in fixed_grid_methods(KS, CS, cross=(10, 20))}
    assert cells == {(k, 20) for k in KS} | {(10, c) for c in CS}
    assert len(cells) == len(KS) + len(CS) - 1


def test_a_task_of_another_benchmark_is_judged_at_its_own_base(tmp_path):
    """ALOHA's paper base is (10, 50): --task-preset insertion=paper-aloha judges that table there, the rest at (10, 20)."""
    ks, cs = (1, 2, 3, 5, 10, 13), (10, 20, 35, 50)
    s = {(1, 50): 0.2, (2, 50): 0.5, (3, 50): 0.8, (5, 50): 0.85, (10, 50): 0.9, (13, 50): 0.9, (10, 10): 0.6}
    aloha = tmp_path / "base-schedule-insertion-full.json"
    aloha.write_text(json.dumps({"task": "insertion", "label": "full", "cells": [
        {"K": k, "C": c, "success": s.get((k, c), 0.85), "episodes": 50} for k in ks for c in cs]}))
    wall = tmp_path / "base-schedule-reach-wall-full.json"
    wall.write_text(json.dumps({"task": "reach-wall-v3", "label": "full", "cells": table(paper_regime())}))
    dsrl = _dsrl_eval(tmp_path / "dsrl", "insertion", [0.6, 0.7], cell=(10.0, 50.0))
    doc = json.loads((dsrl / "summary.json").read_text())  # the sampler folder as shipped: aloha-insertion-full
    (dsrl / "summary.json").write_text(json.dumps({**doc, "sampler": "models/aloha-insertion-full"}))
    r = CliRunner().invoke(app, ["report", "testbed", str(aloha), str(wall), "--task-preset", "insertion=paper-aloha",
                                 "--dsrl", str(dsrl), "--report-dir", str(tmp_path / "r")])
    assert r.exit_code == 0, r.output
    doc = json.loads((tmp_path / "r" / "testbed.json").read_text())
    row = doc["tasks"]["insertion"]["full"]
    assert (row["k0"], row["c0"]) == (10, 50) and row["criteria"]["a"]["value"] == pytest.approx(0.9)
    assert row["criteria"]["b"]["value"] == pytest.approx(0.4) and row["criteria"]["d"]["value"] == pytest.approx(0.3)
    assert row["criteria"]["dsrl"]["value"] == pytest.approx(0.65)
    assert (doc["tasks"]["reach-wall-v3"]["full"]["k0"], doc["tasks"]["reach-wall-v3"]["full"]["c0"]) == (10, 20)
    assert "insertion (10, 50)" in (tmp_path / "r" / "testbed.md").read_text()
    for bad in (["insertion=nope"], ["insertoin=paper-aloha"], ["insertion=paper-aloha", "insertion=metaworld"]):
        args = [x for b in bad for x in ("--task-preset", b)]
        r = CliRunner().invoke(app, ["report", "testbed", str(aloha), *args, "--report-dir", str(tmp_path / "r2")])
        assert r.exit_code == 2 and "--task-preset" in r.output and len(r.output.strip().splitlines()) == 1, r.output
    assert not (tmp_path / "r2").exists()
