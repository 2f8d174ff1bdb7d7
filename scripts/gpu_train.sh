#!/usr/bin/env bash
# One bounded training call on a lent CUDA host (after the .gpuwheels chunks are installed).
#   ITERS=N [RESUME=path.pt] [PRESET=gpu] [EXTRA="--set ..."] bash scripts/gpu_train.sh
# Writes $OUT/run.tgz (config, metrics.csv, events, checkpoints) and $OUT/warpcache.tgz.
set -uo pipefail
export PYTHONPATH=/tmp/site:$PWD PYTHONUNBUFFERED=1
export WARP_CACHE_PATH="${WARP_CACHE_PATH:-/tmp/warpcache}"
OUT="${OUT:-/tmp/out}"; mkdir -p "$OUT" "$WARP_CACHE_PATH"
[ -f .gpucache/warpcache.tgz ] && tar xzf .gpucache/warpcache.tgz -C "$WARP_CACHE_PATH"
nvidia-smi --query-gpu=name --format=csv,noheader | tee "$OUT/gpu.txt"
python -m pip install -q --no-deps --no-build-isolation --target /tmp/site . 2>&1 | grep -v "already exists" | tail -2
args=(--preset "${PRESET:-gpu}" --device cuda --iterations "${ITERS:-20}" --out /tmp/run)
[ -n "${RESUME:-}" ] && args+=(--resume "$RESUME")
# shellcheck disable=SC2086
timeout -s INT -k 40 "${TRAIN_TIMEOUT:-420}" python -m magwarp.cli train "${args[@]}" ${EXTRA:-} 2>&1 | grep -v "^Module" | tail -40 | tee "$OUT/train.log"
tar czf "$OUT/run.tgz" -C /tmp run 2>/dev/null
tar czf "$OUT/warpcache.tgz" -C "$WARP_CACHE_PATH" . 2>/dev/null
MAGWARP_TEST_DEVICE=cuda:0 python -m pytest -q -p no:cacheprovider tests/test_kernels_randomization.py 2>&1 | tail -1 | tee -a "$OUT/train.log"
