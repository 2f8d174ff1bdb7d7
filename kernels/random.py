"""Per-slot RNG state and uniform draws (Warp's PCG hash), with NumPy twins.

Kernels elsewhere never draw random numbers; they consume uniforms written here. Each
slot (e.g. world) keeps a uint32 state in a device array, so repeated launches and CUDA
graph replays give fresh numbers, and the same seed gives the same sequence on every
device. ``seed_rng_ref`` / ``uniform_fill_ref`` reproduce Warp's generator bit for bit.
"""

from __future__ import annotations

import numpy as np
import warp as wp

__all__ = ["seed_rng", "seed_rng_ref", "uniform_fill", "uniform_fill_ref"]


def _as_int32(seed: int) -> int:
    return ((int(seed) + 2**31) % 2**32) - 2**31


@wp.kernel
def _seed_kernel(seed: int, state: wp.array(dtype=wp.uint32)):
    i = wp.tid()
    state[i] = wp.rand_init(seed, i)


@wp.kernel
def _uniform_fill_kernel(state: wp.array(dtype=wp.uint32), out: wp.array2d(dtype=float)):
    i = wp.tid()
    s = state[i]
    for j in range(out.shape[1]):
        out[i, j] = wp.randf(s)
    state[i] = s


def seed_rng(seed: int, state: wp.array) -> None:
    """Initialise ``state`` (uint32 (N,)) with ``wp.rand_init(seed, i)`` per slot i.

    ``seed`` is taken modulo 2^32 (as a signed 32-bit integer).
    """
    wp.launch(
        _seed_kernel,
        dim=state.shape[0],
        inputs=[_as_int32(seed)],
        outputs=[state],
        device=state.device,
    )


def uniform_fill(state: wp.array, out: wp.array) -> None:
    """Fill row i of ``out`` (float32 (N, M)) with M uniforms in [0, 1) from ``state[i]``.

    The advanced state is written back, so the next call continues the sequence.
    """
    wp.launch(
        _uniform_fill_kernel,
        dim=out.shape[0],
        inputs=[state],
        outputs=[out],
        device=state.device,
    )


_M32 = np.uint64(0xFFFFFFFF)


def _pcg(x: np.ndarray) -> np.ndarray:
    x = np.asarray(x, dtype=np.uint64) & _M32
    b = (x * np.uint64(747796405) + np.uint64(2891336453)) & _M32
    c = (((b >> ((b >> np.uint64(28)) + np.uint64(4))) ^ b) * np.uint64(277803737)) & _M32
    return ((c >> np.uint64(22)) ^ c) & _M32


def seed_rng_ref(seed: int, n: int) -> np.ndarray:
    """NumPy twin of :func:`seed_rng`: the (n,) uint32 states."""
    s = np.uint64(_as_int32(seed) & 0xFFFFFFFF)
    return _pcg((s + _pcg(np.arange(n, dtype=np.uint64))) & _M32).astype(np.uint32)


def uniform_fill_ref(state: np.ndarray, m: int) -> tuple[np.ndarray, np.ndarray]:
    """NumPy twin of :func:`uniform_fill`: returns ``(out (N, m) float32, new_state (N,))``."""
    s = np.asarray(state, dtype=np.uint64)
    out = np.empty((s.shape[0], m), dtype=np.float32)
    for j in range(m):
        s = _pcg(s)
        out[:, j] = (s >> np.uint64(8)).astype(np.float32) * np.float32(1.0 / 16777216.0)
    return out, s.astype(np.uint32)
