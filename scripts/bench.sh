#!/usr/bin/env bash
# make bench (full) / make bench-quick: regenerate every report in reports/ from scratch, measured here.
set -euo pipefail
cd "$(dirname "$0")/.."
export HF_HUB_OFFLINE=1 MUJOCO_GL=${MUJOCO_GL:-egl} PYTHONUNBUFFERED=1
MODE=${1:-full}
E=.venv/bin/eqrl
PY=.venv/bin/python
BASE=models/peg-insert-side-v3-base
W=runs/bench
mkdir -p $W reports
if [ "$MODE" = quick ]; then EP=20; SEEDS=4; STEPS=600; PSEEDS=0; PEP=20; Q=--quick; else EP=50; SEEDS=8; STEPS=3000; PSEEDS=0,1,2; PEP=50; Q=; fi
echo "== throughput benchmarks"
$PY -m eqrl_offline.report.bench ingest sampler score train eval $Q
echo "== store, fixed-schedule table (base-schedule.md)"
$E ingest datasets/peg-insert-side-v3 --out $W/store-peg --force >/dev/null
$E eval --sim metaworld:peg-insert-side --sampler $BASE --fixed-grid --episodes $EP --workers 2 --out $W/eval-grid \
  --report-dir reports --no-steps
echo "== scores, analysis and proxy fidelity"
$E score $W/store-peg --sampler $BASE --out $W/scores.parquet --k 1,2,3,5,10,15 --c 5,10,20,40 --seeds $SEEDS --stride 10 \
  --report --report-dir reports --fidelity reports/base-schedule.json
echo "== EQRL, DSRL and ablations: eval and schedule diagnostics"
for p in metaworld dsrl steps-only chunks-only budget-only; do
  $E train-offline $W/store-peg --sampler $BASE --preset $p --steps $STEPS --out $W/ad-$p --force >/dev/null
done
$E eval --sim metaworld:peg-insert-side --sampler $BASE --method base --method dsrl=$W/ad-dsrl --method eqrl=$W/ad-metaworld \
  --method steps-only=$W/ad-steps-only --method chunks-only=$W/ad-chunks-only --method budget-only=$W/ad-budget-only \
  --episodes $EP --workers 2 --out $W/eval-methods --report-dir reports --reference dsrl
$E report schedule $W/eval-methods --out-dir reports
$E viz trajectory $W/eval-methods --episode 0 --method dsrl --method eqrl --out reports/peg-insert-side.rrd
$PY scripts/render_viz_frame.py $W/eval-methods --method eqrl --episode 0 --out docs/viz-frame.png
echo "== the paper's comparison"
$PY -m eqrl_offline.report.paper_table --task peg-insert-side-v3=$W/store-peg=$BASE --seeds $PSEEDS --steps $((STEPS * 2 / 3)) \
  --episodes $PEP --work $W/paper
echo "reports regenerated in reports/"
