"""The gravity-rotation curriculum driving a simulator of your own.

The "simulator" is this program's Warp kernel: a block of unit mass on the steel plane
z = 0, pulled into it by a magnet (``pull`` [m/s^2], one value per world), with Coulomb
friction. magwarp.kernels supplies the training-time schedule on the device
(``curriculum_values``: theta(t) of the paper, here ramped to a ceiling, theta_max = pi),
its broadcast to every world (``broadcast_scalar``) and the rotated per-world gravity
R_y(theta) (0, 0, -g) (``gravity_from_theta``). At each iteration the blocks are
simulated for one second; the table says which magnet pull holds at which inclination.
Every block is checked against the closed form, with gravity from the NumPy twins
``theta_schedule`` and ``gravity_vector``.

    python docs/examples/gravity_rotation.py
"""

from __future__ import annotations

import math

import numpy as np
import warp as wp
from magwarp.kernels import (
    CurriculumSchedule,
    broadcast_scalar,
    curriculum_values,
    gravity_from_theta,
    gravity_vector,
    theta_schedule,
)

PULLS = (2.0, 5.0, 10.0, 20.0, 40.0)  # magnet pull per world [m/s^2]
MU = 0.5  # friction coefficient
DT = 1.0e-3  # [s]
STEPS = 1000  # one simulated second per iteration
SCHEDULE = CurriculumSchedule(theta_max=math.pi)  # floor -> wall -> ceiling


@wp.kernel
def _block_step(
    gravity: wp.array(dtype=wp.vec3),
    pull: wp.array(dtype=float),
    mu: float,
    dt: float,
    x: wp.array(dtype=float),
    v: wp.array(dtype=float),
    off: wp.array(dtype=wp.int32),
):
    w = wp.tid()
    if off[w] != 0:
        return
    g = gravity[w]
    normal = pull[w] - g[2]  # reaction the plane must give, per unit mass (normal +z)
    if normal < 0.0:
        off[w] = 1  # gravity pulls harder away from the plane than the magnet into it
        return
    friction = mu * normal
    if v[w] == 0.0 and wp.abs(g[0]) <= friction:
        return  # static friction holds
    direction = wp.sign(v[w])
    if v[w] == 0.0:
        direction = wp.sign(g[0])
    v[w] = v[w] + (g[0] - direction * friction) * dt  # semi-implicit Euler along x
    x[w] = x[w] + v[w] * dt


def expected(iteration: int) -> tuple[np.ndarray, np.ndarray]:
    """Closed-form outcome of one second per world: (x [m], off flag), from the twins."""
    g = gravity_vector(theta_schedule(iteration, SCHEDULE))
    x, off = np.zeros(len(PULLS)), np.zeros(len(PULLS), dtype=np.int32)
    for w, pull in enumerate(PULLS):
        normal = pull - g[2]
        if normal < 0.0:
            off[w] = 1
        elif abs(g[0]) > MU * normal:
            a = g[0] - math.copysign(MU * normal, g[0])
            x[w] = a * DT**2 * STEPS * (STEPS + 1) / 2.0  # sum of the Euler steps
    return x, off


def main() -> None:
    wp.init()
    device = wp.get_preferred_device()
    n = len(PULLS)
    iteration = wp.zeros(1, dtype=wp.int32, device=device)
    theta1, p1, kappa1 = (wp.zeros(1, dtype=float, device=device) for _ in range(3))
    adhesion1, smooth1 = (wp.zeros(1, dtype=wp.int32, device=device) for _ in range(2))
    theta = wp.zeros(n, dtype=float, device=device)
    gravity = wp.zeros(n, dtype=wp.vec3, device=device)
    pull = wp.array(np.array(PULLS, dtype=np.float32), dtype=float, device=device)
    x = wp.zeros(n, dtype=float, device=device)
    v = wp.zeros(n, dtype=float, device=device)
    off = wp.zeros(n, dtype=wp.int32, device=device)

    print(f"device {device}; x after 1 s [m], 'off' = detached; magnet pull per column")
    print("iteration  theta  " + "".join(f"{p:>9.0f}" for p in PULLS))
    ramp = SCHEDULE.theta_ramp
    for t in [0] + [SCHEDULE.flat_end + ramp * j // 4 for j in range(1, 5)]:
        iteration.fill_(t)
        curriculum_values(iteration, SCHEDULE, theta1, p1, kappa1, adhesion1, smooth1)
        broadcast_scalar(theta1, theta)
        gravity_from_theta(theta, gravity)
        for arr in (x, v, off):
            arr.zero_()
        for _ in range(STEPS):
            wp.launch(_block_step, dim=n, inputs=[gravity, pull, MU, DT], outputs=[x, v, off],
                      device=device)  # fmt: skip
        xs, offs = x.numpy(), off.numpy()
        cells = ["off" if o else f"{xi:.3f}" for xi, o in zip(xs, offs, strict=True)]
        print(f"{t:9d}  {math.degrees(theta1.numpy()[0]):5.1f}  "
              + "".join(f"{c:>9}" for c in cells))  # fmt: skip

        want_g = gravity_vector(theta_schedule(t, SCHEDULE))
        if not np.allclose(gravity.numpy(), want_g[None, :], atol=1e-5):
            raise SystemExit(f"t={t}: gravity {gravity.numpy()[0]} != twin {want_g}")
        want_x, want_off = expected(t)
        if not (np.array_equal(offs, want_off) and np.allclose(xs, want_x, rtol=1e-3, atol=1e-6)):
            raise SystemExit(f"t={t}: blocks {xs}, {offs} != closed form {want_x}, {want_off}")
    print("matches the NumPy twins")


if __name__ == "__main__":
    main()
