"""The recording in a real browser: Rerun's web viewer serves it on 127.0.0.1, headless Chromium (software
rasterizer) opens it, and the screenshot shows the plots drawn, not the loading page (``viz/browser.py``)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from typer.testing import CliRunner

from eqrl_cli.main import app
from eqrl_offline.viz.browser import check_recording, find_browser, judge, screenshot

FIXTURES = Path(__file__).parent / "fixtures"

pytestmark = pytest.mark.slow


def _need_browser():
    pytest.importorskip("websocket", reason="websocket-client (the dev extra) drives Chromium's DevTools")
    if find_browser() is None:
        pytest.skip("no Chromium on this machine (Debian: apt-get install chromium); the browser check needs one")


def _running(needle: str) -> list[str]:
    """Command lines of live processes that mention ``needle``."""
    out = []
    for proc in Path("/proc").iterdir():
        if not proc.name.isdigit() or int(proc.name) == os.getpid():
            continue
        try:
            cmd = (proc / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        if needle in cmd and "pytest" not in cmd:
            out.append(cmd)
    return out


def test_the_judge_tells_the_loading_pages_from_a_drawn_recording():
    """The logo-only page and a blank page are not loaded; neither carries the K and NFE series' colours."""
    loading = judge((FIXTURES / "rerun-viewer-loading.png").read_bytes())
    assert not loading.loaded and loading.k_pixels == loading.nfe_pixels == 0


def test_the_demo_layout_opens_in_chromium(tmp_path, tiny_flow_sampler):
    _need_browser()
    tiny_flow_sampler(tmp_path / "smp")
    r = CliRunner().invoke(app, ["eval", "--sim", "metaworld:peg-insert-side", "--sampler", str(tmp_path / "smp"),
                                 "--out", str(tmp_path / "ev"), "--method", "fixed:3,10", "--method", "fixed:1,16",
                                 "--episodes", "1", "--max-steps", "30"])
    assert r.exit_code == 0, r.output
    rrd = tmp_path / "v.rrd"
    r = CliRunner().invoke(app, ["viz", "trajectory", str(tmp_path / "ev"), "--method", "fixed:3,10",
                                 "--method", "fixed:1,16", "--camera-size", "96", "--out", str(rrd)])
    assert r.exit_code == 0, r.output
    got = check_recording(rrd, tmp_path / "viewer.png", size=(1400, 900), wait_s=120)
    assert got.loaded, got
    assert not _running(str(rrd)) and not _running("eqrl-chromium-")  # no viewer or browser process left behind
    assert got.colours > 200  # panels, text and the camera frames, not a flat page
    assert (tmp_path / "viewer.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    blank = screenshot("about:blank", tmp_path / "blank.png", size=(1400, 900), wait_s=3)
    assert not blank.loaded and blank.colours <= 2
