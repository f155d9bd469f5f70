#!/usr/bin/env bash
# make demo: the whole pipeline on the shipped dataset and base checkpoint, EQRL and DSRL over 3 training seeds
# EQRL_NUMERICS=reproducible (make demo NUMERICS=reproducible) gives the committed bits on any x86-64 CPU.
set -euo pipefail
cd "$(dirname "$0")/.."
export HF_HUB_OFFLINE=1 MUJOCO_GL=${MUJOCO_GL:-egl} PYTHONUNBUFFERED=1
E=.venv/bin/eqrl
export EQRL_NUMERICS=${EQRL_NUMERICS:-fast}
echo "== numerics: $EQRL_NUMERICS"
SECONDS=0
OUT=${DEMO_OUT:-demo-out}
STEPS=${DEMO_STEPS:-2000}
EPISODES=${DEMO_EPISODES:-50}
SEEDS=${DEMO_SEEDS:-0 1 2}
TASK=metaworld:peg-insert-side
BASE=models/peg-insert-side-v3-base
mkdir -p "$OUT"
echo "== 1/6 ingest the shipped LeRobot dataset"
$E ingest datasets/peg-insert-side-v3 --out "$OUT/store" --force
echo "== 2/6 frozen base sampler: shipped at $BASE (made by: $E train-base STORE --out $BASE --steps 15000 --latent-shape full --hidden 256 --seed 0)"
echo "== 3/6 score chunks at every (K, C) against the expert"
$E score "$OUT/store" --sampler $BASE --out "$OUT/scores.parquet" --k 1,2,3,5,10,15 --c 5,10,20,40 --draws 4 --stride 20 \
  --report-dir "$OUT" --force
echo "== 4/6 train-offline: EQRL and DSRL, training seeds $SEEDS ($STEPS gradient steps each, two at a time)"
METHODS=(--method base)
for s in $SEEDS; do
  $E train-offline "$OUT/store" --sampler $BASE --preset metaworld --steps "$STEPS" --seed "$s" --out "$OUT/eqrl-s$s" --force &
  $E train-offline "$OUT/store" --sampler $BASE --preset dsrl --steps "$STEPS" --seed "$s" --out "$OUT/dsrl-s$s" --force &
  wait
  METHODS+=(--method "dsrl-s$s=$OUT/dsrl-s$s" --method "eqrl-s$s=$OUT/eqrl-s$s")
done
FIRST=${SEEDS%% *}
echo "== 5/6 eval --sim on held-out seeds ($EPISODES episodes per method)"
$E eval --sim $TASK --sampler $BASE "${METHODS[@]}" \
  --episodes "$EPISODES" --workers 2 --out "$OUT/eval" --report-dir "$OUT" --reference "dsrl-s$FIRST" --force
echo "== 6/6 viz: DSRL and EQRL (training seed $FIRST) on the same episode"
$E viz trajectory "$OUT/eval" --episode 0 --method "dsrl-s$FIRST" --method "eqrl-s$FIRST" --out "$OUT/demo.rrd" --force
.venv/bin/python -m eqrl_offline.experiments.demo_summary "$OUT"
echo "demo wall time: $((SECONDS / 60)) min $((SECONDS % 60)) s (numerics: $EQRL_NUMERICS)"
