#!/usr/bin/env bash
# Fine-tune a checkpoint (default: the shipped one) on scenes rendered with the real YCB textures
# (the texture set `real`, assets/ycb_google16k), optionally together with scenes of the other
# set, on two CPU cores:
#   1. the point-wise network from INIT's weights, one cycle 5e-5 -> 5e-4 -> 5e-5
#      (POINT_STEPS steps, resumable: run the script again after an interruption);
#   2. at the same time, on the other core, the object keypoint network and then the refiner, each
#      warm-started from INIT's (they read ground-truth crops only, never the point-wise
#      weights: the colours of the crops are what changed);
#   3. the object networks copied into the point-wise checkpoint: RUN/model.pt.
#
# Usage: scripts/train_real_textures.sh [DATA] [RUN]
#   DATA: a MovingCam dataset with the real textures (default data/mv-ycb-movingcam, from
#         `mv6d generate --rig movingcam --scenes 0:600 --textures real --out data/mv-ycb-movingcam`)
#   RUN:  output folder (default runs/real-textures)
# POINT_STEPS (default 3000), OBJECT_EPOCHS (6) and REFINER_EPOCHS (4) size the run.
# INIT (default assets/checkpoints/mv6d_cpu_movingcam.pt) is the checkpoint to start from.
# EXTRA_DATA: more MovingCam datasets whose training scenes join DATA's, space-separated (e.g.
#   data/procedural/mv-ycb-movingcam, the same rig with the procedural textures, so that the
#   network keeps both looks).
set -euo pipefail
data=${1:-data/mv-ycb-movingcam}
run=${2:-runs/real-textures}
shipped=${INIT:-assets/checkpoints/mv6d_cpu_movingcam.pt}
extra=(); for root in ${EXTRA_DATA:-}; do extra+=(--extra-data "$root"); done
export OMP_NUM_THREADS=1 OMP_WAIT_POLICY=PASSIVE
mkdir -p "$run"

point="$run/pointwise"
steps=${POINT_STEPS:-3000}
resume=(); [ -f "$point/latest.pt" ] && resume=(--resume)
mv6d train --config cpu --data "$data" "${extra[@]}" --out "$point" --init-from "$shipped" --steps "$steps" \
    --base-lr 5e-5 --max-lr 5e-4 --cycle-steps "$steps" --eval-every 0 --checkpoint-every 100 \
    --num-workers 1 "${resume[@]}" > "$run/pointwise.log" 2>&1 &
point_pid=$!

(
    [ -f "$run/objects/checkpoint.pt" ] || mv6d train-objects --checkpoint "$shipped" --data "$data" "${extra[@]}" \
        --out "$run/objects" --warm-start --epochs "${OBJECT_EPOCHS:-6}" --lr 3e-4 --eval-every 3 \
        --threads 1 --workers 1 --no-progress
    mkdir -p "$run/refiner"
    [ -f "$run/refiner/crops_train.npz" ] || cp "$run"/objects/crops_*.npz "$run/refiner/"
    [ -f "$run/refiner/checkpoint.pt" ] || mv6d train-objects --checkpoint "$run/objects/checkpoint.pt" --data "$data" "${extra[@]}" \
        --out "$run/refiner" --refiner --warm-start --epochs "${REFINER_EPOCHS:-4}" --lr 3e-4 --eval-every 2 \
        --threads 1 --workers 1 --no-progress
) > "$run/objects.log" 2>&1

wait "$point_pid"
python scripts/copy_object_nets.py --source "$run/refiner/checkpoint.pt" --target "$point/latest.pt" --out "$run/model.pt"
echo "checkpoint: $run/model.pt"
