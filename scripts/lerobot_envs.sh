#!/usr/bin/env bash
# make lerobot-envs: in each of LeRobot's own simulators, a scripted expert recorded through the env (eqrl record
# --sim lerobot:...), a DDIM DiffusionPolicy that lerobot-train makes of it, and eqrl eval --sim lerobot:... of the
# policy at its own (K, C) and a cheaper cell. Short runs (a few minutes here) that show the whole path works; the
# agreement with lerobot-eval is python -m eqrl_offline.experiments.lerobot_agreement (reports/lerobot-eval-agreement).
set -euo pipefail
cd "$(dirname "$0")/.."
export HF_HUB_OFFLINE=1 MUJOCO_GL=${MUJOCO_GL:-egl} PYTHONUNBUFFERED=1
E=.venv/bin/eqrl
W=${LEROBOT_ENVS_OUT:-runs/lerobot-envs}
mkdir -p "$W"

train() {  # train DATA OUT STEPS [extra lerobot-train flags]: a small DDIM DiffusionPolicy, one observation step
  local data=$1 out=$2 steps=$3; shift 3
  rm -rf "$out"
  .venv/bin/lerobot-train --dataset.root="$data" --dataset.repo_id="local/$(basename "$data")" --policy.type=diffusion \
    --policy.noise_scheduler_type=DDIM --policy.pretrained_backbone_weights=null --policy.crop_shape=null \
    --policy.device=cpu --policy.push_to_hub=false --wandb.enable=false --num_workers=0 --output_dir="$out" \
    --steps="$steps" --save_freq="$steps" --batch_size=8 --policy.n_obs_steps=1 "--policy.down_dims=[32,64,128]" \
    --policy.num_train_timesteps=100 --policy.num_inference_steps=10 --seed=0 "$@" > "$out.log" 2>&1 \
    || { tail -20 "$out.log"; exit 1; }
  printf '%s/checkpoints/%06d/pretrained_model' "$out" "$steps"
}

echo "== lerobot:aloha/AlohaTransferCube-v0 (the top camera, 480 x 640; the policy resizes to 48 x 64)"
$E record --sim lerobot:aloha/AlohaTransferCube-v0 --episodes 2 --max-steps 60 --keep-failures --out "$W/aloha-data" --force
P=$(train "$W/aloha-data" "$W/aloha-train" 20 --policy.horizon=64 --policy.n_action_steps=50 "--policy.resize_shape=[48,64]")
$E eval --sim lerobot:aloha/AlohaTransferCube-v0 --sampler "$P" --method base --method fixed:5,50 --episodes 2 \
  --max-steps 100 --out "$W/aloha-eval" --force

echo "== lerobot:metaworld/button-press-topdown-v3 (camera corner2, 480 x 480; the policy resizes to 64 x 64)"
$E record --sim lerobot:metaworld/button-press-topdown-v3 --episodes 2 --out "$W/metaworld-data" --force
P=$(train "$W/metaworld-data" "$W/metaworld-train" 20 --policy.horizon=16 --policy.n_action_steps=8 "--policy.resize_shape=[64,64]")
$E eval --sim lerobot:metaworld/button-press-topdown-v3 --sampler "$P" --method base --method fixed:5,8 --episodes 2 \
  --max-steps 100 --out "$W/metaworld-eval" --force

echo "== lerobot:pusht (state-only) with the shipped policy, and its viz"
$E eval --sim lerobot:pusht --sampler models/lerobot-pusht-ddim --method base --method fixed:5,8 --method fixed:2,8 \
  --episodes 10 --out "$W/pusht-eval" --force
$E viz trajectory "$W/pusht-eval" --episode 0 --method base --out "$W/pusht.rrd" --force
echo "eval logs in $W/"
