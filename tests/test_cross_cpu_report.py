"""scripts/cross_cpu_check.py's report: the table marks what equals the native result under the same branch."""

from __future__ import annotations

import importlib.util
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "cross_cpu_check.py"


def _script():
    spec = importlib.util.spec_from_file_location("cross_cpu_check", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _leg(cpu, branch, result):
    return {"cpu": cpu, "mkl_cbwr": branch, "seconds": 1.0, "result": result, "numpy_simd": ["AVX2"],
            "cpu_capability": "AVX2", "same_as_native": None}


def test_the_ops_table_marks_equal_results_per_branch():
    legs = [_leg("native", "COMPATIBLE", {"matmul": "aaaa1111", "sqrt": "bbbb2222"}),
            _leg("EPYC-Rome", "COMPATIBLE", {"matmul": "aaaa1111", "sqrt": "cccc3333"}),
            _leg("native", "AVX2", {"matmul": "dddd4444", "sqrt": "bbbb2222"}),
            _leg("EPYC-Rome", "AVX2", {"matmul": "aaaa1111", "sqrt": "bbbb2222"})]
    doc = {"host_cpu": "x", "qemu": "7", "workload": "ops", "steps": 1, "max_steps": 1, "rcp_rsqrt_bits": None,
           "legs": legs}
    rows = {ln.split(" | ")[0][2:]: ln.split(" | ")[1:] for ln in _script().report(doc, []) if ln.startswith("| matmul")
            or ln.startswith("| sqrt")}
    # native cells show the hash; an emulated cell is "=" only where it equals native under the same branch
    assert rows["matmul"] == ["`aaaa1111`", "=", "`dddd4444`", "`aaaa1111` |"]
    assert rows["sqrt"] == ["`bbbb2222`", "`cccc3333`", "`bbbb2222`", "= |"]


def test_a_run_table_says_whether_each_leg_equals_native():
    legs = [_leg("native", "COMPATIBLE", {"adaptor": "a1"}), _leg("Haswell-v4", "COMPATIBLE", {"adaptor": "a1"}),
            _leg("EPYC-Rome", "COMPATIBLE", {"adaptor": "b2"})]
    legs[1]["same_as_native"], legs[2]["same_as_native"] = True, False
    doc = {"host_cpu": "x", "qemu": "7", "workload": "gemm", "steps": 20, "max_steps": 1, "rcp_rsqrt_bits": None,
           "legs": legs}
    rows = [ln for ln in _script().report(doc, []) if ln.startswith("| ") and "adaptor" in ln]
    assert [r.split(" | ")[5] for r in rows] == ["—", "yes", "no"]
