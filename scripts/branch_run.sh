#!/usr/bin/env bash
# Start a new run from a numbered checkpoint kept in another run's tarball, or in the
# keep_NAME.tgz beside it (scripts/gpu_train.sh's KEEP checkpoints).
#   bash scripts/branch_run.sh SRC_TGZ CHECKPOINT NEW_NAME [CACHE]
# e.g. bash scripts/branch_run.sh .gpucache/run_full2.tgz iter_000450.pt noprob
# writes CACHE/run_NEW_NAME.tgz (default CACHE=.gpucache): folder run_NEW_NAME with the
# source's config.json, metrics.csv rows before that iteration and the checkpoint as
# checkpoints/last.pt. Resume it with scripts/gpu_train.sh (NAME=NEW_NAME) and the
# ablation flag in EXTRA: the resumed config takes the flag (docs/training.md, Resume).
set -euo pipefail
src="$1"; ckpt="$2"; name="$3"; cache="${4:-.gpucache}"
[ -f "$src" ] || { echo "branch_run: no such tarball: $src" >&2; exit 2; }
tmp="$(mktemp -d)"; trap 'rm -rf "$tmp"' EXIT
tar xzf "$src" -C "$tmp"
keep="$(dirname "$src")/keep_$(basename "$src" | sed 's/^run_//')"
[ -f "$keep" ] && tar xzf "$keep" -C "$tmp"
old="$(find "$tmp" -mindepth 1 -maxdepth 1 -type d -name 'run_*' | head -1)"
[ -n "$old" ] && [ -f "$old/checkpoints/$ckpt" ] || {
  echo "branch_run: $ckpt is not in $src (nor in a keep_ tarball beside it)" >&2; exit 2; }
new="$tmp/out/run_$name"; mkdir -p "$new/checkpoints"
cp "$old/checkpoints/$ckpt" "$new/checkpoints/last.pt"
cp "$old/config.json" "$new/"
k="$(echo "$ckpt" | sed -E 's/^iter_0*([0-9]+)\.pt$/\1/')"
[ -f "$old/metrics.csv" ] && awk -F, -v k="${k:-0}" 'NR == 1 || $1 + 0 < k' \
  "$old/metrics.csv" > "$new/metrics.csv"
mkdir -p "$cache"
tar czf "$cache/run_$name.tgz" -C "$tmp/out" "run_$name"
echo "wrote $cache/run_$name.tgz (from $ckpt of $src)"
