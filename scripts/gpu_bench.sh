#!/usr/bin/env bash
# SAC updates/s, scorer chunks/s and eval episodes/s on the CPU and on the GPU, side by side in one run
# (eqrl_offline/experiments/device_bench.py) -> reports/gpu-bench.md/.json, the card named in it. On a machine without
# CUDA it measures the CPU alone into runs/gpu-bench/ (the committed report stays as it is).
# SECONDS_PER_RATE (default 10) and EPISODES (default 20) size it.
set -euo pipefail
cd "$(dirname "$0")/.."
export HF_HUB_OFFLINE=1 MUJOCO_GL=${MUJOCO_GL:-egl} PYTHONUNBUFFERED=1
PY=${PY:-.venv/bin/python}
if "$PY" -c "import sys, torch; sys.exit(0 if torch.cuda.is_available() else 1)"; then
  DEVICES=cpu,cuda; R=${GPU_BENCH_REPORTS:-reports}
else
  echo "no CUDA device: measuring the CPU alone into runs/gpu-bench"
  DEVICES=cpu; R=runs/gpu-bench
fi
"$PY" -m eqrl_offline.experiments.device_bench --devices "$DEVICES" --seconds "${SECONDS_PER_RATE:-10}" \
  --episodes "${EPISODES:-20}" --report-dir "$R"
