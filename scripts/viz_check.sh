#!/usr/bin/env bash
# make viz-check: a Rerun recording opened in Rerun's own web viewer in headless Chromium, screenshotted once the
# viewer has drawn it, and judged (eqrl_offline/viz/browser.py). REC=demo-out/demo.rrd by default (make demo writes
# it); without one, a small recording of the shipped base sampler (two fixed cells, one 60-step episode) is made.
# SHOT: where the screenshot goes (viz-check/viewer.png). Exits 1 when the viewer did not show the recording.
set -euo pipefail
cd "$(dirname "$0")/.."
export HF_HUB_OFFLINE=1 MUJOCO_GL=${MUJOCO_GL:-egl}
E=.venv/bin/eqrl
REC=${REC:-demo-out/demo.rrd}
SHOT=${SHOT:-viz-check/viewer.png}
bash scripts/install_browser.sh
if [ ! -f "$REC" ]; then
  REC=viz-check/small.rrd
  $E eval --sim metaworld:peg-insert-side --sampler models/peg-insert-side-v3-base --method fixed:3,10 \
    --method fixed:1,20 --episodes 1 --max-steps 60 --out viz-check/eval --force >/dev/null
  $E viz trajectory viz-check/eval --method fixed:3,10 --method fixed:1,20 --out "$REC" --force
fi
.venv/bin/rerun rrd verify "$REC"
.venv/bin/python -m eqrl_offline.viz.browser "$REC" --out "$SHOT" --size "${SIZE:-1600x1000}"
