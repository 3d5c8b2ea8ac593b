#!/usr/bin/env bash
# The `cpu` config trained from random weights on two CPU cores in about two hours
# (docs/experiments.md, "The two-hour CPU recipe"):
#   1. the point-wise network for segmentation and centres only (--keypoint-weight 0: the object
#      networks give the keypoints), in two stages:
#      a. the CNN and a per-pixel segmentation head alone, 2,000 steps with two loader processes
#         (about 14 min; the same weights as with one loader process);
#      b. the full network from it, 5,000 steps with the class-balanced focal loss
#         (--class-balance 0.5);
#   2. the object keypoint network on ground-truth crops of the first 449 training scenes
#      (cutting the crops in 2 processes, then 30 epochs);
#   3. the object refiner on the crops of every training scene (cutting the 450 scenes the first
#      step lacks, then 10 epochs).
# Steps 2 and 3 read only ground truth, never the point-wise weights, so they may run on another
# machine at the same time. With bf16 (below) the schedule takes about 1 h 50 min-1 h 56 min
# (2 h 27 min in float32 on the same machine; 2 h 10 min with bf16 on a slower one; measured
# 2026-12-20 with the CPU ops of then). With the current CPU ops on an AVX2 machine without bf16
# (float32): about 2 h 2 min, each stage's rate measured on 2026-12-24 and multiplied out
# (docs/benchmarks.md, "Training"; the point-wise stage 60 min, 80 with the earlier ops), before
# the CNN trained on channels-last memory, which takes a further 1.09x off a 1-thread step.
#
# Measured result, FixCam, 3 views, ADD-S / ADD(-S) AUC, default inference settings
# (3 object-network passes, 6 refiner steps), with
#     mv6d eval --checkpoint RUN/model.pt --data data/mv-ycb-fixcam --views 3 --method mv6d
#   160 test scenes: 91.9 / 80.2; 360 FixCam scenes (--split all, ids 2000-2199 added):
#   91.5 / 79.8 ± 0.41, the same as float32 (+0.1 ± 0.35).
# Evaluated with 2,048 points per view (`mv6d eval ... --points-per-view 2048`; 469 ms for 3
# views), 92.4 / 81.5 ± 0.38 over the 360 scenes (chosen on 60 other scenes in no table).
# The shipped checkpoint's longer schedule (about 5 h: assets/checkpoints/README.md) gives
# 93.9 / 83.3 (docs/results.md). The point-wise segmentation is what short schedules lack
# (like-coloured objects are confused): 1,500 full steps instead of 5,000 gave 88.4 / 73.6, and
# 5,800 instead of 5,000 gave +0.1 ADD(-S).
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
# bf16 autocast for the point-wise and object stages where the CPU computes bf16 natively (it is
# emulated, and slower, elsewhere); the same accuracy as float32 (docs/experiments.md, "bf16
# autocast on the CPU"). AMP=none or AMP=bf16 overrides the choice.
if [ -z "${AMP:-}" ]; then
    if grep -qw -e avx512_bf16 -e amx_bf16 /proc/cpuinfo 2>/dev/null; then AMP=bf16; else AMP=none; fi
fi

cnn="$run/cnn"
mv6d train --config cpu --data "$data" --out "$cnn" --steps 2000 --base-lr 5e-5 --max-lr 1e-3 \
    --cycle-steps 2000 --image-only --image-seg-weight 1 --points-per-view 64 --eval-every 0 \
    --checkpoint-every 250 --num-workers 2 $(resume_flag "$cnn")

point="$run/pointwise"
mv6d train --config cpu --data "$data" --out "$point" --init-from "$cnn/latest.pt" --steps 5000 \
    --base-lr 5e-5 --max-lr 1e-3 --cycle-steps 5000 --keypoint-weight 0 --image-seg-weight 1 \
    --class-balance 0.5 --eval-every 0 --checkpoint-every 250 --num-workers 1 --amp "$AMP" $(resume_flag "$point")

mv6d train-objects --checkpoint "$point/latest.pt" --data "$data" --out "$run/objects" \
    --scenes 449 --epochs 30 --eval-every 3 --threads 2 --workers 2 --amp "$AMP"

mkdir -p "$run/refiner"
# the refiner's crops start from the object network's (its cache is extended, not rebuilt)
[ -f "$run/refiner/crops_train.npz" ] || cp "$run/objects/crops_train.npz" "$run/objects/crops_test.npz" "$run/refiner/"
mv6d train-objects --checkpoint "$run/objects/checkpoint.pt" --data "$data" --out "$run/refiner" \
    --refiner --epochs 10 --eval-every 2 --threads 2 --workers 2 --amp "$AMP"

cp "$run/refiner/checkpoint.pt" "$run/model.pt"
echo "checkpoint: $run/model.pt"
