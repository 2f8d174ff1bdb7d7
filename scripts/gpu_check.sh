#!/usr/bin/env bash
# GPU smoke + throughput on a lent CUDA host (after the .gpuwheels chunks are installed):
# kernel tests on cuda:0, then wall-hold rollouts through the captured CUDA graph.
set -uo pipefail
export PYTHONPATH=/tmp/site:$PWD PYTHONUNBUFFERED=1
export WARP_CACHE_PATH="${WARP_CACHE_PATH:-/tmp/warpcache}"
OUT="${OUT:-/tmp/out}"; mkdir -p "$OUT"
nvidia-smi --query-gpu=name,driver_version --format=csv,noheader | tee "$OUT/gpu.txt"
python -m pip install -q --no-deps --no-build-isolation --target /tmp/site . 2>&1 | tail -2
MAGWARP_TEST_DEVICE=cuda:0 python -m pytest -q -p no:cacheprovider tests/test_kernels_*.py 2>&1 | tail -3 | tee "$OUT/kernel_tests_cuda.txt"
for w in ${WORLDS:-1024 4096}; do
  python -m magwarp.cli rollout --device cuda --controller hold --theta 90 --worlds "$w" --seconds 2 2>&1 | grep -v "^Module" | tail -4 | tee -a "$OUT/rollout_cuda.txt"
done
tar czf "$OUT/warpcache.tgz" -C "$WARP_CACHE_PATH" . 2>/dev/null || true
