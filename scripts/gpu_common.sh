# Sourced by scripts/gpu_train.sh and scripts/gpu_train_many.sh: the environment of a call
# on a lent CUDA host, and the two steps they share around the training itself.
export PYTHONPATH=/tmp/site:$PWD PYTHONUNBUFFERED=1
export WARP_CACHE_PATH="${WARP_CACHE_PATH:-/tmp/warpcache}"
CACHE="${CACHE:-.gpucache}"; OUT="${OUT:-/tmp/out}"
mkdir -p "$OUT" "$WARP_CACHE_PATH"

# the carried kernel cache, if any, then the project onto /tmp/site (wheels already there)
unpack_cache_and_install() {
  [ -f "$CACHE/warpcache.tgz" ] && tar xzf "$CACHE/warpcache.tgz" -C "$WARP_CACHE_PATH"
  python -m pip install -q --upgrade --no-deps --no-build-isolation --target /tmp/site . 2>&1 \
    | grep -v "already exists" | tail -2
}

# pack_kernel_cache FILE: CUDA binaries only; this host loads the CUBINs it compiles, and
# the PTX twins and the CPU modules (.cpp/.o) of a cache built on the CPU machine are never
# read here (-30 % size)
pack_kernel_cache() {
  tar czf "$1" --exclude='*.ptx' --exclude='*.cpp' --exclude='*.o' \
    -C "$WARP_CACHE_PATH" . 2>/dev/null
}
