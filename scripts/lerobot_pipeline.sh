#!/usr/bin/env bash
# make lerobot-pipeline: the whole pipeline with a LeRobot policy as the frozen sampler. The shipped DDIM
# DiffusionPolicy that lerobot-train wrote (models/reach-wall-strict-v3-ddim, state + environment state, its pre- and
# post-processors applied around every call) runs score -> train-offline -> eval --sim -> viz trajectory on the
# reach-wall testbed task. Small by default (about 4 min on 2 cores); LEROBOT_STEPS / LEROBOT_EPISODES make it larger.
set -euo pipefail
cd "$(dirname "$0")/.."
export HF_HUB_OFFLINE=1 MUJOCO_GL=${MUJOCO_GL:-egl} PYTHONUNBUFFERED=1
E=.venv/bin/eqrl
OUT=${LEROBOT_OUT:-runs/lerobot-pipeline}
STEPS=${LEROBOT_STEPS:-300}
EPISODES=${LEROBOT_EPISODES:-4}
POLICY=${LEROBOT_POLICY:-models/reach-wall-strict-v3-ddim}
TASK=metaworld:reach-wall-strict
mkdir -p "$OUT"
echo "== 1/5 ingest the wall dataset (its observation.environment_state is appended to the state row)"
$E ingest datasets/reach-wall-strict-v3 --out "$OUT/store" --force
echo "== 2/5 score the LeRobot policy's chunks against the expert"
$E score "$OUT/store" --sampler "$POLICY" --out "$OUT/scores.parquet" --k 1,3,10 --c 10,20 --draws 2 --stride 40 --force
echo "== 3/5 train-offline: an EQRL adaptor on the frozen LeRobot policy ($STEPS steps)"
$E train-offline "$OUT/store" --sampler "$POLICY" --preset metaworld --steps "$STEPS" --seed 0 --out "$OUT/eqrl" --force
echo "== 4/5 eval --sim: the base schedule and the adaptor ($EPISODES episodes each)"
$E eval --sim $TASK --sampler "$POLICY" --method base --method "eqrl=$OUT/eqrl" --episodes "$EPISODES" --workers 2 \
  --out "$OUT/eval" --report-dir "$OUT" --force
echo "== 5/5 viz: the adaptor's first episode"
$E viz trajectory "$OUT/eval" --episode 0 --method eqrl --out "$OUT/trajectory.rrd" --force
