"""Holding force of a tilted EPM foot, computed in a plain Warp program.

The program's own kernel places a foot resting on its rim, tilted by a few degrees,
and writes one air gap per face sample point. magwarp.kernels supplies the face
quadrature (``face_sample_points``) and the differentiable gap law on the device
(``gap_force_wp``); a second kernel of the program sums the weighted point forces
per foot. A ``wp.Tape`` then gives dF/dlift, the stiffness of the magnetic pull.
Both results are checked against the NumPy twin ``gap_force``.

    python docs/examples/adhesion_warp.py
"""

from __future__ import annotations

import numpy as np
import warp as wp
from magwarp.kernels import face_sample_points, gap_force, gap_force_wp

FACE_RADIUS = 0.031  # [m] MARVEL-class foot face
F0 = 697.0  # [N] holding force at zero gap
TILTS_DEG = (0.0, 0.25, 0.5, 1.0, 2.0, 5.0)


@wp.kernel
def _rim_gaps(
    points: wp.array(dtype=wp.vec3),
    tilt: wp.array(dtype=float),
    lift: wp.array(dtype=float),
    radius: float,
    gaps: wp.array(dtype=float),
):
    i, k = wp.tid()  # foot i, face sample point k
    p = points[k]
    # tilted about the face's x axis; the lowest rim point (y = -R) sits at lift[i]
    gaps[i * points.shape[0] + k] = lift[i] + (p[1] + radius) * wp.sin(tilt[i])


@wp.kernel
def _weighted_sum(
    point_force: wp.array(dtype=float),
    weights: wp.array(dtype=float),
    foot_force: wp.array(dtype=float),
):
    i, k = wp.tid()
    wp.atomic_add(foot_force, i, weights[k] * point_force[i * weights.shape[0] + k])


def foot_forces(tilt_rad: np.ndarray, lift_m: np.ndarray, device) -> tuple[np.ndarray, np.ndarray]:
    """Force per foot [N] and its derivative w.r.t. the lift [N/m], on ``device``."""
    points, weights = face_sample_points(FACE_RADIUS, k=9)
    n, k = len(tilt_rad), len(weights)
    pts = wp.array(points.astype(np.float32), dtype=wp.vec3, device=device)
    w = wp.array(weights.astype(np.float32), dtype=float, device=device)
    tilt = wp.array(tilt_rad.astype(np.float32), dtype=float, device=device)
    lift = wp.array(lift_m.astype(np.float32), dtype=float, device=device, requires_grad=True)
    gaps = wp.zeros(n * k, dtype=float, device=device, requires_grad=True)
    point_force = wp.zeros(n * k, dtype=float, device=device, requires_grad=True)
    force = wp.zeros(n, dtype=float, device=device, requires_grad=True)

    tape = wp.Tape()
    with tape:
        wp.launch(_rim_gaps, dim=(n, k), inputs=[pts, tilt, lift, FACE_RADIUS], outputs=[gaps],
                  device=device)  # fmt: skip
        gap_force_wp(gaps, point_force, f0=F0)
        wp.launch(_weighted_sum, dim=(n, k), inputs=[point_force, w], outputs=[force],
                  device=device)  # fmt: skip
    tape.backward(grads={force: wp.ones(n, dtype=float, device=device)})
    return force.numpy(), lift.grad.numpy()


def twin_forces(tilt_rad: np.ndarray, lift_m: np.ndarray) -> np.ndarray:
    """The same sum with the NumPy twin, in float64."""
    points, weights = face_sample_points(FACE_RADIUS, k=9)
    gaps = lift_m[:, None] + (points[None, :, 1] + FACE_RADIUS) * np.sin(tilt_rad)[:, None]
    return (gap_force(gaps, F0) * weights[None, :]).sum(axis=1)


def main() -> None:
    wp.init()
    device = wp.get_preferred_device()
    tilt = np.radians(np.array(TILTS_DEG))

    # on the rim (lift 0): the force kept at each tilt
    force, _ = foot_forces(tilt, np.zeros_like(tilt), device)
    expected = twin_forces(tilt, np.zeros_like(tilt))
    print(f"device {device}; foot resting on its rim, K = 9 face points")
    print(" tilt [deg]   force [N]   % of F0")
    for deg, f in zip(TILTS_DEG, force, strict=True):
        print(f"{deg:10.2f}  {f:10.1f}  {100.0 * f / F0:8.1f}")
    if not np.allclose(force, expected, rtol=1e-4):
        raise SystemExit(f"kernel {force} != twin {expected}")

    # 0.2 mm above the steel: dF/dlift from the tape against central differences
    lift = np.full_like(tilt, 0.2e-3)
    _, dforce = foot_forces(tilt, lift, device)
    h = 1e-6
    fd = (twin_forces(tilt, lift + h) - twin_forces(tilt, lift - h)) / (2.0 * h)
    print("dF/dlift at 0.2 mm [N/mm]:", np.array2string(dforce * 1e-3, precision=1))
    if not np.allclose(dforce, fd, rtol=1e-3):
        raise SystemExit(f"tape gradient {dforce} != finite differences {fd}")
    print("matches the NumPy twin")


if __name__ == "__main__":
    main()
