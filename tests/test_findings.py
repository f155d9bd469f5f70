"""reports/FINDINGS.md is what the reports' JSON renders: every figure on it is read from a JSON twin."""

import json
import shutil
from pathlib import Path

from eqrl_offline.report.findings import NAME, render, write

REPORTS = Path(__file__).resolve().parents[1] / "reports"


def test_the_committed_findings_page_is_what_the_reports_json_renders():
    assert (REPORTS / NAME).read_text() == render(REPORTS), "reports/FINDINGS.md is stale: run `make findings`"


def test_a_figure_on_the_page_moves_with_its_json(tmp_path):
    for name in ("testbed.json", "headroom-reach-wall-strict.json", "paper-table.json"):
        shutil.copy(REPORTS / name, tmp_path / name)
    before = render(tmp_path)
    doc = json.loads((tmp_path / "headroom-reach-wall-strict.json").read_text())
    doc["latents"]["gaussian"]["held_out"]["phase"]["success"] = 0.123
    (tmp_path / "headroom-reach-wall-strict.json").write_text(json.dumps(doc))
    after = render(tmp_path)
    assert "0.98 @ 0.148" in before and "0.12 @ 0.148" in after and "0.12 @ 0.148" not in before
    assert "## Offline → online" not in after  # a section without its reports is left out
    assert write(tmp_path).read_text() == after
