#!/usr/bin/env bash
# The `cpu` config trained from scratch on two CPU cores in about two hours (issue 4's budget):
#   1. the point-wise network for segmentation and centres only (--keypoint-weight 0: the object
#      networks give the keypoints), in two stages:
#      a. the CNN and a per-pixel segmentation head alone, 2,000 steps (15 min measured);
#      b. the full network from it, 1,500 steps with the class-balanced focal loss
#         (--class-balance 0.5; 24-29 min measured);
#   2. the object keypoint network on ground-truth crops of the first 449 training scenes
#      (30 epochs, 38 min measured, plus the time to cut the crops);
#   3. the object refiner on the crops of every training scene (10 epochs, 33 min measured, plus
#      the time to cut the crops the first step lacks).
# Steps 2 and 3 read only ground truth, never the point-wise weights, so they may run on another
# machine at the same time.
#
# Measured result (docs/experiments.md, "Ninth session"; the point-wise network of step 1 with
# the shipped object networks, which steps 2 and 3 reproduce): FixCam, 160 test scenes, 3 views,
# ADD-S / ADD(-S) AUC 88.4 / 73.6: SHORT of issue 4's targets (90 / 80), which the shipped
# checkpoint's longer schedule (about 5 h: assets/checkpoints/README.md) reaches (94.1 / 83.6).
# The point-wise segmentation is what the two hours lack: like-coloured objects are confused.
# The seventh session's single 2,000-step stage gave 86.4 / 71.0.
#
# Usage: scripts/train_cpu_recipe.sh [DATA] [RUN]
#   DATA: a MovingCam dataset (default data/mv-ycb-movingcam, from
#         `mv6d generate --rig movingcam --scenes 0:1000 --out data/mv-ycb-movingcam --workers 2`)
#   RUN:  output folder (default runs/cpu-recipe); RUN/model.pt is the finished checkpoint.
# Run again after an interruption: each point-wise stage resumes where it stopped (a finished one
# is a no-op), and the object steps reuse the crops already cut into RUN.
set -euo pipefail
data=${1:-data/mv-ycb-movingcam}
run=${2:-runs/cpu-recipe}
export OMP_NUM_THREADS=${OMP_NUM_THREADS:-1} OMP_WAIT_POLICY=PASSIVE
mkdir -p "$run"

resume_flag() { if [ -f "$1/latest.pt" ]; then echo --resume; fi; }

cnn="$run/cnn"
mv6d train --config cpu --data "$data" --out "$cnn" --steps 2000 --base-lr 5e-5 --max-lr 1e-3 \
    --cycle-steps 2000 --image-only --image-seg-weight 1 --points-per-view 64 --eval-every 0 \
    --checkpoint-every 250 --num-workers 1 $(resume_flag "$cnn")

point="$run/pointwise"
mv6d train --config cpu --data "$data" --out "$point" --init-from "$cnn/latest.pt" --steps 1500 \
    --base-lr 5e-5 --max-lr 1e-3 --cycle-steps 1500 --keypoint-weight 0 --image-seg-weight 1 \
    --class-balance 0.5 --eval-every 0 --checkpoint-every 250 --num-workers 1 $(resume_flag "$point")

mv6d train-objects --checkpoint "$point/latest.pt" --data "$data" --out "$run/objects" \
    --scenes 449 --epochs 30 --eval-every 3 --threads 2

mkdir -p "$run/refiner"
# the refiner's crops start from the object network's (its cache is extended, not rebuilt)
[ -f "$run/refiner/crops_train.npz" ] || cp "$run/objects/crops_train.npz" "$run/objects/crops_test.npz" "$run/refiner/"
mv6d train-objects --checkpoint "$run/objects/checkpoint.pt" --data "$data" --out "$run/refiner" \
    --refiner --epochs 10 --eval-every 2 --threads 2

cp "$run/refiner/checkpoint.pt" "$run/model.pt"
echo "checkpoint: $run/model.pt"
