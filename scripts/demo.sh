#!/usr/bin/env bash
# make demo: the whole pipeline on the shipped dataset and base checkpoint (about 6 minutes on 2 cores after setup).
set -euo pipefail
cd "$(dirname "$0")/.."
export HF_HUB_OFFLINE=1 MUJOCO_GL=${MUJOCO_GL:-egl} PYTHONUNBUFFERED=1
E=.venv/bin/eqrl
OUT=${DEMO_OUT:-demo-out}
STEPS=${DEMO_STEPS:-2000}
EPISODES=${DEMO_EPISODES:-50}
TASK=metaworld:peg-insert-side
BASE=models/peg-insert-side-v3-base
mkdir -p "$OUT"
echo "== 1/6 ingest the shipped LeRobot dataset"
$E ingest datasets/peg-insert-side-v3 --out "$OUT/store" --force
echo "== 2/6 frozen base sampler: shipped at $BASE (made by: $E train-base STORE --out $BASE --steps 15000 --latent full --hidden 256 --seed 0)"
echo "== 3/6 score chunks at every (K, C) against the expert"
$E score "$OUT/store" --sampler $BASE --out "$OUT/scores.parquet" --k 1,2,3,5,10,15 --c 5,10,20,40 --seeds 4 --stride 20 \
  --report --report-dir "$OUT"
echo "== 4/6 train-offline: EQRL and DSRL ($STEPS gradient steps each)"
$E train-offline "$OUT/store" --sampler $BASE --preset metaworld --steps "$STEPS" --out "$OUT/eqrl" --force
$E train-offline "$OUT/store" --sampler $BASE --preset dsrl --steps "$STEPS" --out "$OUT/dsrl" --force
echo "== 5/6 eval --sim on held-out seeds ($EPISODES episodes per method)"
$E eval --sim $TASK --sampler $BASE --method base --method dsrl="$OUT/dsrl" --method eqrl="$OUT/eqrl" \
  --episodes "$EPISODES" --workers 2 --out "$OUT/eval" --report-dir "$OUT" --reference dsrl
echo "== 6/6 viz: DSRL and EQRL on the same episode"
$E viz trajectory "$OUT/eval" --episode 0 --method dsrl --method eqrl --out "$OUT/demo.rrd"
.venv/bin/python -m eqrl_offline.report.demo_summary "$OUT"
