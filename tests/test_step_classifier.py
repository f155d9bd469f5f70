"""classifier-steps (eqrl/step_classifier.py): the K*(o) labels from a hand-made scores table, the q-level rule, a fit
that learns a state-dependent label, and ``eqrl train-classifier`` through the CLI (round trip, refusals)."""

from __future__ import annotations

import json

import numpy as np
import polars as pl
import pytest
from typer.testing import CliRunner

from eqrl_cli.main import app
from eqrl_offline.data import Store
from eqrl_offline.eqrl.step_classifier import (
    ClassifierConfig,
    ClassifierSteps,
    fit,
    k_from_probs,
    step_labels,
)
from eqrl_offline.sim.methods import build_scheduler, parse_method


def _scores(sums: dict[int, dict[int, list[float]]], c: int = 20) -> pl.DataFrame:
    rows = [{"row": r, "K": k, "C": c, "sum": v, "drift": 0.0} for r, per in sums.items() for k, vs in per.items() for v in vs]
    return pl.DataFrame(rows)


def test_labels_are_the_fewest_steps_within_delta_of_the_states_best():
    h = 20
    sc = _scores({0: {1: [10.0, 10.0], 2: [1.0, 1.0], 10: [0.0, 0.0]},   # K = 2 is exactly 10 % of the spread off
                  1: {1: [0.0, 0.2], 2: [1.0, 1.0], 10: [2.0, 2.0]},     # K = 1 is best
                  2: {1: [9.0, 11.0], 2: [3.0, 3.0], 10: [0.0, 0.0]}})   # only K = 10 is within 10 %
    rows, labels, ks = step_labels(sc, c0=20, horizon=h, delta=0.1)
    assert ks == [1, 2, 10] and rows.tolist() == [0, 1, 2] and labels.tolist() == [1, 0, 2]
    assert step_labels(sc, 20, h, delta=0.0)[1].tolist() == [2, 0, 2]  # delta 0: the best K itself
    # "best" reads a state's best draw, "mean" the mean over its draws: one lucky K = 1 draw moves only "best"
    lucky = _scores({3: {1: [0.0, 10.0], 2: [2.0, 2.0], 10: [1.0, 1.0]}})
    assert step_labels(lucky, 20, h, 0.1, label="best")[1].tolist() == [0]
    assert step_labels(lucky, 20, h, 0.1, label="mean")[1].tolist() == [2]
    with pytest.raises(Exception, match="no rows at C = 5"):
        step_labels(sc, c0=5, horizon=h, delta=0.1)


def test_the_level_q_picks_the_fewest_steps_whose_cumulative_probability_reaches_q():
    p = np.array([[0.6, 0.3, 0.1], [0.1, 0.1, 0.8]])
    assert k_from_probs(p, [1, 2, 10], 0.5).tolist() == [1, 10]
    assert k_from_probs(p, [1, 2, 10], 0.85).tolist() == [2, 10]
    assert k_from_probs(p, [1, 2, 10], 1.0).tolist() == [10, 10]


def test_the_fit_learns_a_label_that_depends_on_the_state():
    rng = np.random.default_rng(0)
    x = rng.standard_normal((600, 3)).astype(np.float32)
    y = (x[:, 1] > 0).astype(int) * 2  # class 0 or 2 by the sign of one coordinate
    net, info = fit(x, y, 3, ClassifierConfig(steps=400, seed=0))
    assert info["val_accuracy"] > 0.9 and info["val_accuracy_majority_class"] < 0.7
    net2, info2 = fit(x, y, 3, ClassifierConfig(steps=400, seed=0))
    assert info2 == info  # same seed, same numbers


def test_train_classifier_cli_round_trip_and_eval_scheduler(store3, tiny_flow_sampler, tmp_path):
    from eqrl_offline.sampler import load_sampler

    smp = tiny_flow_sampler(tmp_path / "smp", horizon=20, store=Store(store3))
    sc = tmp_path / "s.parquet"
    r = CliRunner().invoke(app, ["score", str(store3), "--sampler", str(smp), "--out", str(sc), "--k", "1,2,5",
                                 "--c", "5,10", "--draws", "2", "--stride", "20"])
    assert r.exit_code == 0, r.output
    out = tmp_path / "cls"
    args = ["train-classifier", str(store3), "--scores", str(sc), "--c0", "10", "--steps", "50", "--out"]
    r = CliRunner().invoke(app, [*args, str(out)])
    assert r.exit_code == 0, r.output
    doc = json.loads((out / "config.json").read_text())
    assert doc["ks"] == [1, 2, 5] and doc["c0"] == 10 and sum(doc["label_counts"].values()) == doc["states"] > 0
    assert (out / "model.safetensors").is_file() and not list(tmp_path.glob(".cls.*"))
    # same seed, same bytes
    assert CliRunner().invoke(app, [*args, str(tmp_path / "cls2")]).exit_code == 0
    assert (out / "model.safetensors").read_bytes() == (tmp_path / "cls2" / "model.safetensors").read_bytes()
    # the eval scheduler: K from the classifier, C = its C0; q = 1 spends the most steps the classifier allows
    sampler = load_sampler(smp)
    lo = build_scheduler(parse_method(f"classifier-steps:0.01={out}"), sampler)
    hi = build_scheduler(parse_method(f"classifier-steps:1={out}"), sampler)
    assert isinstance(lo, ClassifierSteps) and parse_method(f"classifier-steps={out}").name == "classifier-steps"
    named = parse_method(f"mine=classifier-steps:0.7:{out}")  # NAME=classifier-steps[:Q]:DIR names it
    assert named.name == "mine" and named.classifier == (str(out), 0.7) and named.C == 10
    obs = Store(store3).states()[:40]
    d_lo, d_hi = lo.decide(obs, np.random.default_rng(0)), hi.decide(obs, np.random.default_rng(0))
    assert set(d_lo.K.tolist()) <= {1, 2, 5} and (d_hi.K >= d_lo.K).all() and (d_hi.K == 5).all()
    assert (d_lo.C == 10).all() and d_lo.w.shape == (40, *sampler.latent_shape)
    # the eval log records which classifier weights each classifier-steps method read (what a re-run reuses by)
    from eqrl_offline.eqrl.step_classifier import classifier_digest

    ev = tmp_path / "ev"
    r = CliRunner().invoke(app, ["eval", "--sim", "metaworld:peg-insert-side", "--sampler", str(smp), "--episodes", "1",
                                 "--max-steps", "5", "--no-steps", "--reference", "none", "--method",
                                 f"classifier-steps:0.5={out}", "--out", str(ev)])
    assert r.exit_code == 0, r.output
    info = json.loads((ev / "summary.json").read_text())["info"]
    assert info["classifiers"] == {"classifier-steps:0.5": classifier_digest(out)} and len(classifier_digest(out)) == 16


def test_train_classifier_and_its_method_refuse_bad_input_in_one_line(store3, tiny_flow_sampler, tmp_path):
    from eqrl_offline.errors import EqrlError
    from eqrl_offline.sampler import load_sampler

    smp = tiny_flow_sampler(tmp_path / "smp", horizon=20, store=Store(store3))
    sc = tmp_path / "s.parquet"
    assert CliRunner().invoke(app, ["score", str(store3), "--sampler", str(smp), "--out", str(sc), "--k", "1,2",
                                    "--c", "5", "--draws", "2", "--stride", "30"]).exit_code == 0
    out = tmp_path / "cls"
    base = ["train-classifier", str(store3), "--scores", str(sc), "--out", str(out), "--steps", "20"]
    # scores whose meta names another store
    alien = tmp_path / "alien.parquet"
    alien.write_bytes(sc.read_bytes())
    meta = json.loads(sc.with_suffix(".meta.json").read_text())
    alien.with_suffix(".meta.json").write_text(json.dumps({**meta, "store_fingerprint": "0" * 64}))
    cases = [(["--delta", "1.5"], "--delta"), (["--label-rule", "median"], "--label-rule"),
             (["--c0", "7"], "is not a scored C"),
             (["--scores", str(alien)], "was scored on another store"),
             (["--scores", str(tmp_path / "none.parquet")], "none.meta.json")]
    for extra, msg in cases:
        r = CliRunner().invoke(app, [*base, *extra, "--c0" if "--c0" not in extra else "--seed",
                                     "5" if "--c0" not in extra else "0"])
        assert r.exit_code == 2 and msg in r.output, (extra, r.output)
        assert len(r.output.strip().splitlines()) == 1, r.output
        assert not out.exists()
    assert CliRunner().invoke(app, [*base, "--c0", "5"]).exit_code == 0
    r = CliRunner().invoke(app, [*base, "--c0", "5"])  # an existing --out without --force
    assert r.exit_code == 2 and "--force" in r.output
    # the method: a bad level, a folder that is no classifier, a classifier of another sampler
    for bad, msg in ((f"classifier-steps:0={out}", "0 < Q <= 1"), (f"classifier-steps:x={out}", "0 < Q <= 1"),
                     (f"classifier-steps={smp}", "is not a step classifier folder")):
        with pytest.raises(EqrlError, match=msg):
            parse_method(bad)
    other = load_sampler(tiny_flow_sampler(tmp_path / "other", horizon=20, store=Store(store3), seed=1))
    with pytest.raises(EqrlError, match="was trained on scores of sampler"):
        build_scheduler(parse_method(f"classifier-steps={out}"), other)
