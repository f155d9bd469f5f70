"""The experiment dispatcher: independent runs local or on Ray, a failed run retried once and then reported."""

from __future__ import annotations

import pytest

from eqrl_offline.experiments.runner import Dispatcher, RunFailed, RunRecord, project_runs_per_h


def flaky(marker) -> list[str]:
    """Fails the first time (and leaves a marker), succeeds the second."""
    return ["sh", "-c", f"test -f {marker} || {{ touch {marker}; echo first try failed >&2; exit 1; }}"]


@pytest.mark.parametrize("engine", ["local", "ray"])
def test_a_failed_run_is_retried_once_then_reported(engine, tmp_path):
    if engine == "ray":
        pytest.importorskip("ray")
    d = Dispatcher(engine, None, 2)
    recs = d([flaky(tmp_path / "m1"), ["true"]])
    assert [r.returncode for r in recs] == [0, 0] and [r.attempts for r in recs] == [2, 1]
    with pytest.raises(RunFailed, match=r"1 run\(s\) failed after a retry; first: sh -c exit 3 \(exit 3\)") as e:
        d([["sh", "-c", "exit 3"], ["true"]])
    assert e.value.records[0].attempts == 2
    assert len(d.records) == 4 and d.runs_per_h() > 0
    if engine == "ray":
        import ray

        ray.shutdown()


def test_projection_adds_the_measured_overhead_to_the_run_cost():
    recs = [RunRecord(["x"], seconds=10.0, attempts=1) for _ in range(4)]
    # 4 runs of 10 s on 2 CPUs in 25 s of wall: overhead (25 * 2 - 40) / 4 = 2.5 s per run
    assert project_runs_per_h(recs, 25.0, 2, nodes=4, cpus_per_node=2) == pytest.approx(3600 * 8 / 12.5)
    assert project_runs_per_h([], 1.0, 2, 4, 2) == 0.0


def test_the_compute_log_sums_every_invocation_of_a_driver(tmp_path):
    from eqrl_offline.experiments.runner import compute_record

    log = tmp_path / "work" / "runs.jsonl"
    assert compute_record(log) is None
    Dispatcher("local", None, 2, log=log)([["true"], ["true"], ["true"]])
    again = Dispatcher("local", None, 2, log=log)  # a re-run of the driver: what it runs adds to the same log
    again([["sleep", "0.2"]])
    again([])  # nothing left to run: no wave is logged
    rec = compute_record(log)
    assert rec["runs"] == 4 and rec["waves"] == 2 and len(log.read_text().splitlines()) == 2
    assert rec["run_h"] * 3600 >= 0.2 and rec["wall_h"] * 3600 >= 0.2
    assert rec["runs_per_h"] == pytest.approx(4 / rec["wall_h"])
