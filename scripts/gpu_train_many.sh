#!/usr/bin/env bash
# Several bounded trainings at once on one lent CUDA host: one scripts/gpu_train.sh per run,
# in parallel, sharing the GPU, the install and the kernel cache.
#   RUNS="nocurr26 600 ; noprob26 600 --no-probabilistic --checkpoint-every 25" \
#     [CACHE=dir] [TRAIN_TIMEOUT=s] [KEEP_<name>="iter_000575.pt ..."] bash scripts/gpu_train_many.sh
# RUNS holds up to five entries split by ";", each "NAME ITERS [train options...]" (NAME,
# ITERS and EXTRA of gpu_train.sh). Each run resumes from $CACHE/run_NAME.tgz when that is
# carried, else starts fresh. Brings back $OUT/run_NAME.tgz per run (what the next call
# carries), keep_NAME.tgz for a run with KEEP_<name>, $OUT/logs.tgz (every run's train log,
# iterations.txt and TensorBoard events) and $OUT/warpcache.tgz: at most 8 files.
set -uo pipefail
WORK=/tmp/out_many
die() { echo "gpu_train_many: $*" >&2; exit 2; }

IFS=';' read -r -a entries <<< "${RUNS:-}"
specs=()
for e in "${entries[@]}"; do
  read -r -a words <<< "$e"
  [ ${#words[@]} -eq 0 ] && continue
  [ ${#words[@]} -ge 2 ] || die "entry '$e' needs a NAME and ITERS"
  [[ ${words[0]} =~ ^[A-Za-z0-9_]+$ ]] || die "run name '${words[0]}' is not letters, digits or _"
  [[ ${words[1]} =~ ^[0-9]+$ ]] || die "ITERS of ${words[0]} is '${words[1]}', not a number"
  specs+=("$e")
done
[ ${#specs[@]} -ge 1 ] || die "RUNS is empty (e.g. RUNS=\"noprob26 600 --no-probabilistic\")"
[ ${#specs[@]} -le 5 ] || die "${#specs[@]} runs: at most 5 fit the 8 files a call brings back"
names=$(for e in "${specs[@]}"; do read -r n _ <<< "$e"; echo "$n"; done)
[ "$(sort <<< "$names" | uniq -d)" = "" ] || die "a run name appears twice in RUNS"

source "$(dirname "$0")/gpu_common.sh"  # after the checks: bad RUNS touch nothing
rm -rf "$WORK"; mkdir -p "$WORK"
unpack_cache_and_install
pids=()
for e in "${specs[@]}"; do
  read -r name iters extra <<< "$e"
  keep_var="KEEP_$name"
  mkdir -p "$WORK/$name"
  OUT="$WORK/$name" NAME="$name" ITERS="$iters" EXTRA="${extra:-}" KEEP="${!keep_var:-}" \
    CACHE="$CACHE" SKIP_SETUP=1 EVAL_EPISODES=0 bash scripts/gpu_train.sh \
    > "$WORK/$name/call.log" 2>&1 &
  pids+=($!)
done
wait "${pids[@]}"
for name in $names; do
  mv "$WORK/$name/run_$name.tgz" "$OUT/" 2>/dev/null
  mv "$WORK/$name/keep_$name.tgz" "$OUT/" 2>/dev/null
  cat "$WORK/$name/iterations.txt" 2>/dev/null
  tail -4 "$WORK/$name/train_$name.log" 2>/dev/null
done
tar czf "$OUT/logs.tgz" -C "$WORK" .
pack_kernel_cache "$OUT/warpcache.tgz"
ls -la "$OUT"
