#!/usr/bin/env bash
# Every dataset the results page (scripts/make_results.py) and the training scripts read, written
# by `mv6d generate` (resumable: complete scenes are skipped, so run it again after an
# interruption). With 2 worker processes on two CPU cores, about 1.6 s per MovingCam scene and
# 1 s per FixCam scene when nothing else runs.
#
# The datasets are rendered with the real YCB textures; the FixCam test ids once more with the
# procedural ones (data/procedural/mv-ycb-fixcam) for the texture-robustness table.
#
# Usage: scripts/generate_datasets.sh [WORKERS]
#   MOVINGCAM_SCENES (default 0:1000) sizes the MovingCam set (training and test scenes).
set -euo pipefail
workers=${1:-2}
export OMP_NUM_THREADS=1
generate() { mv6d generate --workers "$workers" "$@"; }
# The FixCam test ids of Table I: 9, 19, ..., 599 and 1009, 1019, ..., 1999.
fixcam_test=$(python -c "print(','.join(str(i) for i in [*range(9, 600, 10), *range(1009, 2000, 10)]))")

generate --rig movingcam --scenes "${MOVINGCAM_SCENES:-0:1000}" --out data/mv-ycb-movingcam --textures real
generate --rig fixcam --scenes "$fixcam_test" --out data/mv-ycb-fixcam --textures real
generate --rig fixcam --scenes 0:60 --out data/mustshow-fixcam --textures real
generate --rig wigglecam --scenes 0:60 --out data/mustshow-wigglecam --textures real
generate --rig fixcam --scenes "$fixcam_test" --out data/procedural/mv-ycb-fixcam --textures procedural
