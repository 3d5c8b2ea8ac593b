#!/usr/bin/env bash
# GPU check in one command: the CUDA test cases, training steps of the paper preset with bf16
# autocast off and on (steps/s, peak memory), and its inference time for 1, 3 and 5 views beside
# SyMFM6D's V100 times. Prints figures for docs/benchmarks.md and writes them as JSON too.
# Installs nothing. Budgeted to stay well under 8 minutes on one H100 / H200: each AMP setting's
# timed training stops after 100 s (--max-train-s) and reports the steps it did.
#
# Usage: scripts/gpu_check.sh
#   GPU_CHECK_JSON  where the JSON goes (default: $OUT/gpu_check.json where OUT is set, else ./gpu_check.json)
#   PYTHON          interpreter (default: .venv/bin/python where it exists, else python3)
#   GPU_CHECK_ARGS  extra options for benchmarks/gpu_check.py (e.g. "--steps 100")
set -euo pipefail
die() { echo "gpu_check: $*" >&2; exit 1; }

repo=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
json=${GPU_CHECK_JSON:-${OUT:-.}/gpu_check.json}
json=$(realpath -m "$json")  # before the cd below, so that a relative path means the caller's folder
if [[ -z ${PYTHON:-} ]]; then
    PYTHON=python3
    [[ -x $repo/.venv/bin/python ]] && PYTHON=$repo/.venv/bin/python
fi
cd "$repo"
# Without the editable install (a bare GPU machine) the package is found from the checkout.
export PYTHONPATH=$repo${PYTHONPATH:+:$PYTHONPATH}

# Fail early and clearly without a GPU: every figure below would be a CPU one.
command -v nvidia-smi >/dev/null || die "nvidia-smi not found: no NVIDIA driver on this machine"
gpu=$(nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader) \
    || die "nvidia-smi found no usable GPU"
"$PYTHON" -c 'import sys, torch; sys.exit(0 if torch.cuda.is_available() else 1)' \
    || die "$PYTHON: torch sees no CUDA device (a CPU-only torch build, or no driver)"
echo "nvidia-smi: $gpu"
echo "torch: $("$PYTHON" -c 'import torch; print(torch.__version__, "CUDA", torch.version.cuda)')"

# 1. The tests with a CUDA case: test_meanshift parametrises its devices with "cuda" where CUDA
#    is available (ids [cuda]); test_device_resolution checks that "auto" resolves to CUDA.
#    A failure is reported at the end, after the benchmarks, so that one run gives every figure.
echo -e "\n== CUDA tests"
log=$(mktemp)
trap 'rm -f "$log"' EXIT
tests_rc=0
"$PYTHON" -m pytest -p no:xdist -p no:cacheprovider -v tests/test_meanshift.py tests/test_distributed.py \
    -k "cuda or test_device_resolution" 2>&1 | tee "$log" || tests_rc=$?
summary=$(tail -n 1 "$log" | sed -E 's/^=+ *| *=+$//g')
# No passing [cuda] case means the CUDA path went untested (e.g. the parametrisation changed).
if ! grep -q '\[cuda\] PASSED' "$log"; then
    summary="no [cuda] case passed; $summary"
    [[ $tests_rc != 0 ]] || tests_rc=1
fi
extra=$("$PYTHON" -c 'import json, sys; print(json.dumps({"tests": {"rc": int(sys.argv[1]), "summary": sys.argv[2]}}))' \
    "$tests_rc" "$summary")

# 2 and 3. Training and inference figures (benchmarks/gpu_check.py says what is measured).
echo -e "\n== paper preset on the GPU"
# shellcheck disable=SC2086  # GPU_CHECK_ARGS is a list of options
"$PYTHON" benchmarks/gpu_check.py --device cuda --json "$json" --extra "$extra" ${GPU_CHECK_ARGS:-}

if [[ $tests_rc != 0 ]]; then
    die "CUDA tests failed (pytest exit $tests_rc: $summary); the figures above are still written to $json"
fi
echo "CUDA tests: $summary"
