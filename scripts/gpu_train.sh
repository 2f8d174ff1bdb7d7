#!/usr/bin/env bash
# One bounded training call on a lent CUDA host (after the .gpuwheels chunks are installed).
#   NAME=full ITERS=N [PRESET=gpu] [EXTRA="--no-probabilistic ..."] [TRAIN_TIMEOUT=s] \
#     [TRAIN_CMD="scripts/train_probe.py"] \
#     [KEEP="iter_000450.pt ..."] [EVAL_EPISODES=100] [EVAL_EXTRA="--set ..."] \
#     bash scripts/gpu_train.sh
# Resumes from $CACHE/run_$NAME.tgz when it is carried (the run folder of the previous
# call), else starts fresh. Writes $OUT/run_$NAME.tgz (config, metrics.csv,
# checkpoints/last.pt: what the next call carries, so it stays small next to a wheel chunk
# and the kernel cache under the 64 MiB a call may carry), $OUT/keep_$NAME.tgz (the
# numbered checkpoints named in KEEP, newest first while they fit KEEP_MIB, default 15: a
# file over 16 MiB does not come back; the ones left out are named in iterations.txt),
# $OUT/events_$NAME.tgz (this call's TensorBoard events, not carried), $OUT/train_$NAME.log
# (the GPU's name first) and $OUT/warpcache.tgz. EVAL_EPISODES=N then evaluates last.pt on
# the GPU (magwarp eval, N episodes at p_attach 1.0 and 0.85, at most EVAL_TIMEOUT s) into
# $OUT/eval_$NAME.json;
# EVAL_EXTRA goes to that eval (e.g. an env override the run trained with, without env.);
# EVAL_EXTRA2, when set, runs a second eval with those options into $OUT/eval_${NAME}_2.json
# (at most 8 files come back from a call: this makes 8).
# SKIP_SETUP=1 leaves the kernel cache, the install and warpcache.tgz to the caller
# (scripts/gpu_train_many.sh runs several of these at once on one GPU).
set -uo pipefail
source "$(dirname "$0")/gpu_common.sh"
NAME="${NAME:-full}"; RUN="/tmp/run_$NAME"; RAW="/tmp/train_raw_$NAME.log"
SKIP_SETUP="${SKIP_SETUP:-0}"
# solver warnings and Warp's module-load lines, kept out of the logs
NOISE="^Module\|linesearch\|warn_overflow\|limit reached"
[ "$SKIP_SETUP" = 1 ] || unpack_cache_and_install
START=$(mktemp)  # this call's start, for its own event files
GPU=$(nvidia-smi --query-gpu=name --format=csv,noheader 2>/dev/null | head -1); echo "$GPU"
args=(--preset "${PRESET:-gpu}" --device cuda --iterations "${ITERS:-20}" --out "$RUN")
if [ -f "$CACHE/run_$NAME.tgz" ]; then
  rm -rf "$RUN"; tar xzf "$CACHE/run_$NAME.tgz" -C /tmp
  # --device cuda again: a run folder trained on the CPU would otherwise resume there
  args=(--resume "$RUN/checkpoints/last.pt" --device cuda --iterations "${ITERS:-20}" --out "$RUN")
fi
# the iteration a checkpoint would run next (0 = none), printed at both ends of the call so
# that a carried run folder can be told from another call's
next_iteration() {
  python -c "import sys, torch; print(torch.load(sys.argv[1], map_location='cpu', weights_only=False)['iteration'])" \
    "$RUN/checkpoints/last.pt" 2>/dev/null || echo 0
}
echo "run $NAME: starts at iteration $(next_iteration)" | tee "$OUT/iterations.txt"
# shellcheck disable=SC2086
timeout -s INT -k 40 "${TRAIN_TIMEOUT:-420}" python ${TRAIN_CMD:--m magwarp.cli train} "${args[@]}" \
  ${EXTRA:-} > "$RAW" 2>&1
{ echo "gpu: $GPU"; grep -v "$NOISE" "$RAW" | tail -150; } > "$OUT/train_$NAME.log"
# how much the filter hid (a flood of solver warnings slows a call down)
{ echo "filtered lines: $(grep -c "$NOISE" "$RAW")"
  grep "$NOISE" "$RAW" | cut -c1-160 | sort | uniq -c | sort -rn | head -5; } \
  >> "$OUT/train_$NAME.log"
tail -5 "$OUT/train_$NAME.log"
echo "run $NAME: ends at iteration $(next_iteration)" | tee -a "$OUT/iterations.txt"
files=$(cd /tmp && find "run_$NAME" -type f ! -name 'iter_*.pt' ! -name 'events.out.*')
# shellcheck disable=SC2086
(cd /tmp && tar czf "$OUT/run_$NAME.tgz" $files)
# KEEP, newest first, within KEEP_MIB (checkpoints hardly compress)
kept=""; budget=$(( ${KEEP_MIB:-15} * 1048576 ))
for k in $(printf '%s\n' ${KEEP:-} | sort -r); do
  f="$RUN/checkpoints/$k"; [ -f "$f" ] || continue
  size=$(stat -c %s "$f")
  if [ "$size" -le "$budget" ]; then
    kept="$kept run_$NAME/checkpoints/$k"; budget=$((budget - size))
  else
    echo "not brought back (over KEEP_MIB): $k" | tee -a "$OUT/iterations.txt"
  fi
done
# shellcheck disable=SC2086
[ -n "$kept" ] && (cd /tmp && tar czf "$OUT/keep_$NAME.tgz" $kept)
(cd /tmp && find "run_$NAME" -name 'events.out.*' -newer "$START" -print0 \
  | tar czf "$OUT/events_$NAME.tgz" --null -T -)
[ "$SKIP_SETUP" = 1 ] || pack_kernel_cache "$OUT/warpcache.tgz"
# evaluate_last JSON [eval options...]: last.pt on the GPU, EVAL_EPISODES episodes
evaluate_last() {
  local json=$1; shift
  timeout -k 10 "${EVAL_TIMEOUT:-150}" python -m magwarp.cli eval --policy "$RUN/checkpoints/last.pt" \
    --device cuda --episodes "$EVAL_EPISODES" --worlds "$EVAL_EPISODES" --label "$NAME" \
    --json "$json" "$@" 2>&1 | grep -v "$NOISE" | tail -12
}
# shellcheck disable=SC2086
if [ "${EVAL_EPISODES:-0}" -gt 0 ] && [ -f "$RUN/checkpoints/last.pt" ]; then
  evaluate_last "$OUT/eval_$NAME.json" ${EVAL_EXTRA:-}
  # a second condition, e.g. the flat stage's training condition "--set adhesion.f0=0"
  [ -n "${EVAL_EXTRA2:-}" ] && evaluate_last "$OUT/eval_${NAME}_2.json" ${EVAL_EXTRA2}
fi
ls -la "$OUT"
