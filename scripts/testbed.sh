#!/usr/bin/env bash
# The testbed in the paper's regime (reports/testbed.md): for each wall task with two-strategy demonstrations and each
# shipped frozen sampler (full and tiled latent flow samplers, and the LeRobot DDIM policy), the fixed-schedule table, the four criteria, the offline step
# preference and the proxy fidelity. The tables hold the cells the criteria read: the row C = C0 and the column K = K0
# through (K0, C0) = (10, 20) (--base; TESTBED_GRID=full for every cell of K x C). `make testbed` (50 episodes per
# cell, about 45 min on 2 cores, 4 min of it the DDIM policy's table) or `scripts/testbed.sh quick` (10 episodes per cell, into runs/testbed-quick).
set -euo pipefail
cd "$(dirname "$0")/.."
export HF_HUB_OFFLINE=1 MUJOCO_GL=${MUJOCO_GL:-egl} PYTHONUNBUFFERED=1
MODE=${1:-full}
E=.venv/bin/eqrl
TASKS=${TESTBED_TASKS:-"reach-wall push-wall pick-place-wall"}
# the samplers whose chunks are scored offline (the LeRobot DDIM policy gets its fixed-schedule table only: scoring
# 24 cells x 8 draws of its UNet would take about 20 min here)
SCORED=${TESTBED_SCORED:-"full tiled"}
LABELS=${TESTBED_LABELS:-all}  # e.g. "ddim": only those samplers are (re-)evaluated
if [ "$MODE" = quick ]; then
  W=runs/testbed-quick; R=$W/reports; EP=10; DRAWS=4; STRIDE=20
else
  W=runs/testbed; R=${TESTBED_REPORTS:-reports}; EP=50; DRAWS=8; STRIDE=10
fi
GRID="--base 10,20"
# TESTBED_REPORT_ONLY=1: no runs, only the report, re-judged from the tables and records already in the report folder
ONLY=${TESTBED_REPORT_ONLY:-0}
[ "$ONLY" = 1 ] && TASKS=""
[ "${TESTBED_GRID:-cross}" = full ] && GRID=
mkdir -p "$W" "$R"
for t in $TASKS; do
  task=$t-strict
  store=$W/store-$task
  $E ingest datasets/$task-v3 --out "$store" --force >/dev/null
  # every shipped sampler of the task: models/<task>-strict-v3-<label> (full, tiled; ddim where lerobot-train made one)
  for model in models/$task-v3-*/; do
    [ -d "$model" ] || continue  # no shipped sampler for this task
    model=${model%/}; lab=${model##*-v3-}
    case " $LABELS " in *" $lab "*|" all ") ;; *) continue ;; esac
    echo "== $task / $lab: fixed-schedule table ($EP episodes per cell)"
    # shellcheck disable=SC2086
    $E eval --sim metaworld:$task --sampler "$model" --fixed-grid $GRID --episodes $EP --workers 2 --no-steps \
      --out "$W/grid-$task-$lab" --report-dir "$R" --label "$lab" --force | tail -1
    case " $SCORED " in *" $lab "*) ;; *) continue ;; esac
    echo "== $task / $lab: scores, proxy fidelity and the offline step preference"
    $E score "$store" --sampler "$model" --out "$W/scores-$task-$lab.parquet" --k 1,2,3,5,10,15 --c 5,10,20,40 \
      --peers --base 10,20 \
      --draws $DRAWS --stride $STRIDE --force >/dev/null
    $E report scores "$W/scores-$task-$lab.parquet" --store "$store" --name "store-$task-$lab" --report-dir "$R" \
      --fidelity "$R/base-schedule-$task-$lab.json" | tail -1
    $E report steps "$W/scores-$task-$lab.parquet" --name "$task-$lab" --report-dir "$R"
  done
done
# ground-truth compute sensitivity (reports/compute-sensitivity-<task>.md): an EQRL adaptor (metaworld preset, seed 0)
# per task on the full-latent sampler, then every query of 20 held-out base episodes (eval seed 3) branched at
# (2, 20), (10, 20), (15, 20), (10, 5), (10, 40), 8 rollouts each; about 6 min per task here
SENS=${TESTBED_SENS_TASKS:-"reach-wall push-wall pick-place-wall"}
[ "$ONLY" = 1 ] && SENS=""
if [ "$MODE" = quick ]; then SEP=3; SRO=2; SSTEPS=200; else SEP=20; SRO=8; SSTEPS=3000; fi
for t in $SENS; do
  task=$t-strict; store=$W/store-$task; model=models/$task-v3-full
  [ -d "$model" ] || continue
  [ -f "$store/manifest.json" ] || $E ingest datasets/$task-v3 --out "$store" --force >/dev/null
  echo "== $task / full: EQRL adaptor ($SSTEPS steps) and compute sensitivity ($SEP episodes, $SRO rollouts per branch)"
  $E train-offline "$store" --sampler "$model" --out "$W/eqrl-$task-full" --steps $SSTEPS --seed 0 --force >/dev/null
  $E sensitivity --sim metaworld:$task-v3 --sampler "$model" --adaptor "$W/eqrl-$task-full" --episodes $SEP \
    --rollouts $SRO --workers 2 --report-dir "$R" | tail -1
  # the adaptor's schedule at the scored states, and the training-free peers' signals there (AAC, DVAC: the
  # scores.peers.parquet that score --peers wrote)
  $E report schedule "$store" --adaptor "$W/eqrl-$task-full" --sampler "$model" --scores "$W/scores-$task-full.parquet" \
    --report-dir "$R" | head -1
done
# one success-NFE frontier (reports/frontier-<task>.md) on the fixed-schedule table's own episodes (eval seed 0):
# the training-free peers (BID, AAC, DVAC, classifier-steps), the EQRL adaptor above (mode schedule, and sampled), EQRL of two more training
# seeds, and DSRL at (10, 20) and at the two cheaper cells on the K path, (5, 20) and (3, 20); about 22 min per task
FRONT=${TESTBED_FRONTIER_TASKS:-"reach-wall"}
[ "$ONLY" = 1 ] && FRONT=""
for t in $FRONT; do
  task=$t-strict; store=$W/store-$task; model=models/$task-v3-full; A=$W/eqrl-$task-full
  [ -d "$A" ] || continue
  M=(--method "eqrl=mode:$A" --method "eqrl-sampled=$A")
  for kc in "3 20" "5 20" "10 20"; do set -- $kc
    $E train-offline "$store" --sampler "$model" --preset dsrl --steps $SSTEPS --seed 0 --out "$W/dsrl-$task-$1-$2" \
      --force --set k0=$1 --set c0=$2 >/dev/null
    M+=(--method "dsrl-$1-$2=mode:$W/dsrl-$task-$1-$2")
  done
  for seed in 1 2; do
    $E train-offline "$store" --sampler "$model" --steps $SSTEPS --seed $seed --out "$A-s$seed" --force >/dev/null
    M+=(--method "eqrl-s$seed=mode:$A-s$seed")
  done
  # classifier-steps: a step classifier fit offline to the scores (labels from the best draw, and from the mean)
  for lab in best mean; do
    $E train-classifier "$store" --scores "$W/scores-$task-full.parquet" --label-rule $lab --out "$W/cls-$task-$lab" \
      --force >/dev/null
  done
  for q in 0.5 0.9 0.99; do M+=(--method "classifier-steps-best:$q=classifier-steps:$q:$W/cls-$task-best"); done
  M+=(--method "classifier-steps-mean:0.99=classifier-steps:0.99:$W/cls-$task-mean")
  for d in 10,3,0.00005 10,3,0.0001 10,3,0.0003 10,3,0.001 5,3,0.0003; do M+=(--method "dvac:$d"); done
  $E eval --sim metaworld:$task-v3 --sampler "$model" --episodes $EP --seeds 0 --workers 2 --no-steps \
    --out "$W/frontier-$task" --reference none --force "${M[@]}" --method bid:4,10,5 --method bid:4,10,20 \
    --method bid:4,2,20 --method aac:4,10,0.003 --method aac:4,10,0.03 --method aac:4,10,0.3 | tail -1
  $E report frontier "$R/base-schedule-$task-full.json" --eval "$W/frontier-$task" --report-dir "$R" | tail -1
done
# the report judges the table of every shipped sampler of every wall task found in the report folder (so a partial
# re-run, e.g. TESTBED_TASKS=push-wall, keeps the other rows); today's iid-noise tasks stay in it too: their rows show
# the other regime (fewer steps are better)
TABLES=()
for t in reach-wall push-wall pick-place-wall; do
  for model in models/$t-strict-v3-*/; do
    [ -d "$model" ] || continue
    model=${model%/}; f=$R/base-schedule-$t-strict-${model##*-v3-}.json
    [ -f "$f" ] && TABLES+=("$f")
  done
done
# the harder variants of scripts/variants.sh, where their tables are in the report folder
for f in "$R"/base-schedule-*-strict-*.json; do
  [ -f "$f" ] || continue
  case " ${TABLES[*]} " in *" $f "*) ;; *) TABLES+=("$f") ;; esac
done
# ALOHA's tables (scripts/aloha.sh), judged at the paper's ALOHA base (10, 50)
BASES=()
for t in insertion transfer-cube; do
  for f in "$R"/base-schedule-$t-*.json; do [ -f "$f" ] && TABLES+=("$f"); done
  ls "$R"/base-schedule-$t-*.json >/dev/null 2>&1 && BASES+=(--task-preset "$t=paper-aloha")
done
OLD=()
for t in peg-insert-side assembly pick-out-of-hole; do
  [ -f "$R/base-schedule-$t.json" ] && OLD+=("$R/base-schedule-$t.json")
done
# criterion (e) from the headroom reports of scripts/headroom.sh, where they exist
HEAD=()
for f in "$R"/headroom-*.json; do [ -f "$f" ] && HEAD+=(--headroom "$f"); done
# DSRL at (K0, C0) over training seeds, where scripts/variants.sh measured it: is the task below the ceiling?
for d in runs/variants/dsrl-check-*/ runs/aloha/dsrl-check-*/; do [ -f "$d/summary.json" ] && HEAD+=(--dsrl "${d%/}"); done
# and the records the report kept of earlier ones (dsrl-check-<task>-<sampler>.json; a folder given too wins)
for f in "$R"/dsrl-check-*.json; do [ -f "$f" ] && HEAD+=(--dsrl "$f"); done
$E report testbed "${OLD[@]}" "${TABLES[@]}" "${HEAD[@]}" "${BASES[@]}" --report-dir "$R"
