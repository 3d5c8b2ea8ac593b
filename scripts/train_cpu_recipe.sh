#!/usr/bin/env bash
# The `cpu` config trained from scratch on two CPU cores in 2 h 10 min (each stage measured
# alone, docs/experiments.md, "Eleventh session"; issue 4's budget: about 2 h):
#   1. the point-wise network for segmentation and centres only (--keypoint-weight 0: the object
#      networks give the keypoints), in two stages:
#      a. the CNN and a per-pixel segmentation head alone, 2,000 steps with two loader
#         processes (14 min 25 s; the same weights as with one, which took 14 min 47 s);
#      b. the full network from it, 5,000 steps with the class-balanced focal loss
#         (--class-balance 0.5; 70 min);
#   2. the object keypoint network on ground-truth crops of the first 449 training scenes
#      (cutting the crops in 2 processes 2 min 49 s, then 30 epochs 21.5 min);
#   3. the object refiner on the crops of every training scene (cutting the 450 scenes the first
#      step lacks 2 min 42 s, then 10 epochs 18.5 min).
# Steps 2 and 3 read only ground truth, never the point-wise weights, so they may run on another
# machine at the same time.
#
# Measured result, FixCam, 160 test scenes, 3 views, ADD-S / ADD(-S) AUC (issue 4's targets:
# 90 / 80), two trainings of this schedule, measured with
#     mv6d eval --checkpoint RUN/model.pt --data data/mv-ycb-fixcam --views 3 --method mv6d
#   with the default inference settings (3 object-network passes, 6 refiner steps, chosen on
#   60 fresh FixCam scenes that are in no table):            91.8 / 80.2 and 92.5 / 80.3;
#   with the earlier defaults (2 passes, 4 steps):           91.8 / 79.5 and 92.4 / 80.2.
# These are on the test scenes an earlier machine generated; the shipped checkpoint scores
# 0.6 ADD(-S) lower on the same ids generated again on a later machine (docs/experiments.md,
# "Twelfth session"). A third training on data generated there scored 91.5 / 79.8 (79.6 ± 0.4
# over 360 FixCam scenes; about 2 h 27 min on that machine; "Thirteenth session"): the schedule
# lands just below the 80 target, not above it.
# bf16 autocast for steps 1b, 2 and 3 (below; "Fourteenth session"): the same accuracy (91.5 / 79.8
# over 360 FixCam scenes against 91.6 / 79.6) in about 1 h 50 min-1 h 56 min on the thirteenth
# session's machine (same-day A/Bs, "Fifteenth session": a 1b step -19 to -28%, an epoch of 2 -34%
# and of 3 -30%); 2 h 10 min on a slower machine where float32 took about 2 h 53 min. 5,800
# steps in 1b instead of 5,000 gave +0.1 ADD(-S), so the schedule keeps 5,000.
# Evaluated with 2,048 points per view (`mv6d eval ... --points-per-view 2048`; 469 ms for 3 views)
# the bf16 schedule scores 92.4 / 81.5 ± 0.4 over 360 FixCam scenes, over both targets (chosen
# on 60 other fresh scenes; "Fifteenth session").
# The shipped checkpoint's longer schedule (about 5 h: assets/checkpoints/README.md) gives
# 93.9 / 83.3 (docs/results.md). The point-wise segmentation is what short
# schedules lack (like-coloured objects are confused): 1,500 full steps instead of 5,000 gave
# 88.4 / 73.6.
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
# emulated, and slower, elsewhere); the same accuracy as float32 ("Fourteenth session"). AMP=none
# or AMP=bf16 overrides the choice.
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
