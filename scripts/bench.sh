#!/usr/bin/env bash
# make bench (full) regenerates every report in reports/ from scratch, measured here (about 2 h on 2 cores);
# make bench-quick runs the same steps smaller and writes to runs/bench-quick/reports, so the committed figures stay.
set -euo pipefail
cd "$(dirname "$0")/.."
export HF_HUB_OFFLINE=1 MUJOCO_GL=${MUJOCO_GL:-egl} PYTHONUNBUFFERED=1
MODE=${1:-full}
E=.venv/bin/eqrl
PY=.venv/bin/python
TASKS="peg-insert-side assembly pick-out-of-hole"   # the paper table's tasks (shipped datasets and base samplers)
if [ "$MODE" = quick ]; then
  W=runs/bench-quick; R=$W/reports; EP=10; SEEDS=2; STRIDE=40; STEPS=300; PSEEDS=0; PEP=10; CKEP=5; Q=--quick; GRID="--grid-k 1,10 --grid-c 5,40"
else
  W=runs/bench; R=reports; EP=50; SEEDS=8; STRIDE=10; STEPS=3000; PSEEDS=0,1,2; PEP=50; CKEP=20; Q=; GRID=
fi
mkdir -p $W $R
echo "== throughput benchmarks -> $R"
$PY -m eqrl_offline.experiments.bench ingest sampler score train eval scale online numerics aloha lerobot $Q --report-dir $R
echo "== the ALOHA experts on held-out seeds -> $R/aloha-experts.md"
$PY -m eqrl_offline.experiments.aloha_experts --episodes "$([ "$MODE" = quick ] && echo 5 || echo 50)" --report-dir $R
echo "== eqrl eval --sim lerobot:pusht against lerobot-eval's rollout -> $R/lerobot-eval-agreement.md"
$PY -m eqrl_offline.experiments.lerobot_agreement --policy models/lerobot-pusht-ddim --env pusht \
  --episodes "$([ "$MODE" = quick ] && echo 4 || echo 50)" --envs "$([ "$MODE" = quick ] && echo 4 || echo 10)" \
  --note "lerobot-train, 4,000 steps on datasets/lerobot-pusht" --out $R/lerobot-eval-agreement
echo "== several seeds in one process -> $R/seed-batch-bench.md"
if [ "$MODE" = quick ]; then $PY -m eqrl_offline.experiments.seed_batch --seeds 2 --seconds 2 --report-dir $R
else $PY -m eqrl_offline.experiments.seed_batch --seeds 2,4,10 --seconds 20 --report-dir $R; fi
echo "== reader fuzz -> $R/fuzz.md"; $PY scripts/fuzz_readers.py --cases "$([ "$MODE" = quick ] && echo 1000 || echo 10000)" --report-dir $R
PAPER_TASKS=()
for t in $TASKS; do
  store=$W/store-$t; base=models/$t-v3-base
  echo "== $t: store, fixed-schedule table (base-schedule-$t.md), scores and proxy fidelity"
  $E ingest datasets/$t-v3 --out $store --force >/dev/null
  # shellcheck disable=SC2086
  $E eval --sim metaworld:$t --sampler $base --fixed-grid $GRID --episodes $EP --workers 2 --out $W/eval-grid-$t --report-dir $R --no-steps --force
  $E score $store --sampler $base --out $W/scores-$t.parquet --k 1,2,3,5,10,15 --c 5,10,20,40 --draws $SEEDS --stride $STRIDE \
    --report-dir $R --fidelity $R/base-schedule-$t.json --force
  PAPER_TASKS+=(--task "$t-v3=$store=$base=$W/scores-$t.parquet")
done
echo "== peg-insert-side: EQRL, DSRL and ablations, eval, schedule diagnostics and the recording"
store=$W/store-peg-insert-side; base=models/peg-insert-side-v3-base
A=$W/adaptors
for m in eqrl dsrl steps-only chunks-only budget-only; do
  p=$m; [ $m = eqrl ] && p=metaworld
  $E train-offline $store --sampler $base --preset $p --steps $STEPS --out $A/$m --force >/dev/null
done
$E eval --sim metaworld:peg-insert-side --sampler $base --method base --method dsrl=$A/dsrl --method eqrl=$A/eqrl \
  --method steps-only=$A/steps-only --method chunks-only=$A/chunks-only --method budget-only=$A/budget-only \
  --episodes $EP --workers 2 --out $W/eval-methods --report-dir $R --reference dsrl --force
$E report schedule $W/eval-methods --report-dir $R
$E viz trajectory $W/eval-methods --episode 0 --method dsrl --method eqrl --out $R/peg-insert-side.rrd --force
echo "== the paper's comparison on ${TASKS// /, } (the iid-noise regime: reports/paper-table-iid.md)"
$PY -m eqrl_offline.experiments.paper_table "${PAPER_TASKS[@]}" --seeds $PSEEDS --steps $((STEPS * 2 / 3)) \
  --episodes $PEP --ckpt-episodes $CKEP --work $W/paper --report-dir $R --name paper-table-iid --fresh
for t in $TASKS; do  # offline schedule diagnostics of every task's seed-0 EQRL adaptor; closed loop for the other two
  P=$W/paper/$t-v3/seed${PSEEDS%%,*}
  $E report schedule $W/store-$t --adaptor $P/eqrl --sampler models/$t-v3-base --scores $W/scores-$t.parquet --report-dir $R
  [ $t = peg-insert-side ] || $E report schedule $P/eval --report-dir $R
done
echo "== the testbed in the paper's regime (reports/testbed.md; scripts/testbed.sh)"
if [ "$MODE" = quick ]; then bash scripts/testbed.sh quick; TB=runs/testbed-quick; else bash scripts/testbed.sh full; TB=runs/testbed; fi
echo "== the paper's comparison on the testbed, with the training-free peers (reports/paper-table.md; about 2 h here)"
TB_TASKS=()
for t in reach-wall push-wall pick-place-wall; do
  task=$t-strict
  TB_TASKS+=(--task "$task-v3=$TB/store-$task=models/$task-v3-full=$TB/scores-$task-full.parquet")
done
$PY -m eqrl_offline.experiments.paper_table "${TB_TASKS[@]}" --seeds $PSEEDS --steps $((STEPS * 2 / 3)) \
  --episodes $PEP --ckpt-episodes $CKEP --calib-episodes $((CKEP)) --work $W/paper-testbed --report-dir $R --table-label full --peers --fresh
echo "== make demo (reports/demo.md)"
DEMO_OUT=$W/demo DEMO_STEPS=$((STEPS * 2 / 3)) DEMO_EPISODES=$EP bash scripts/demo.sh
cp $W/demo/demo.md $R/demo.md
echo "reports regenerated in $R/"
