"""Pull-off of one EPM foot in a differentiable Newton simulation (docs/differentiable.md).

A 0.2 kg foot (a box, 62 x 62 x 26 mm, the EPM disc face underneath) rests on the steel
plane z = 0, held by the reluctance gap law through the env's face-force kernel
(``face_wrench_wp``, K = 9 points) and pulled straight up by a force ramp. Newton's
``SolverSemiImplicit`` integrates it at a small step on the CPU, on a ``wp.Tape``; the
outputs are the foot's height at the end and the detachment time (the face's lowest
point passing 1 mm), and their gradients w.r.t. g0 from the tape, each checked against a
central finite difference of the whole simulation.

Run: ``python docs/examples/pull_off.py`` (about 10 s on one CPU core).
"""

from __future__ import annotations

import contextlib
import time
from dataclasses import dataclass

import newton
import numpy as np
import warp as wp
from magwarp.kernels.adhesion import face_wrench_wp, gap_params_array
from magwarp.kernels.reference.adhesion import AdhesionConfig, face_sample_points


@dataclass(frozen=True)
class PullOff:
    """The scene. Lengths m, forces N, times s."""

    f0: float = 697.0  # EPM holding force at zero gap
    g0: float = 0.36e-3  # reluctance gap scale (the differentiated parameter)
    mass: float = 0.2  # foot
    half: tuple[float, float, float] = (0.031, 0.031, 0.013)  # box half extents
    face_radius: float = 0.031
    contact_ke: float = 2.0e6  # foot-plane penalty stiffness per contact point [N/m]
    contact_kd: float = 300.0  # [N s/m]
    pull_rate: float = 5.0e4  # ramp [N/s]: reaches F0 after ~14 ms
    duration: float = 0.020
    dt: float = 2.0e-5
    detach_gap: float = 1.0e-3  # detachment: the face's lowest point above this gap


@wp.kernel
def _ramp_pull(body_f: wp.array(dtype=wp.spatial_vector), rate: float, t: float):
    wp.atomic_add(body_f, 0, wp.spatial_vector(wp.vec3(0.0, 0.0, rate * t), wp.vec3(0.0)))


@wp.kernel
def _height(body_q: wp.array(dtype=wp.transform), out: wp.array(dtype=float), i: int):
    out[i] = wp.transform_get_translation(body_q[0])[2]


class Simulation:
    """The foot, the plane, the solver and one Newton state per step (for the tape)."""

    def __init__(self, scene: PullOff, device: str = "cpu"):
        self.scene = scene
        self.device = device
        hx, hy, hz = scene.half
        # start at the static equilibrium under magnet + weight: no transient before the pull
        sink = (scene.f0 + 9.81 * scene.mass) / (4.0 * scene.contact_ke)
        builder = newton.ModelBuilder(up_axis=newton.Axis.Z)
        shape = newton.ModelBuilder.ShapeConfig(
            density=scene.mass / (8.0 * hx * hy * hz),
            ke=scene.contact_ke,
            kd=scene.contact_kd,
            kf=0.0,
            mu=0.0,
        )
        body = builder.add_body(xform=wp.transform((0.0, 0.0, hz - sink), wp.quat_identity()))
        builder.add_shape_box(body, hx=hx, hy=hy, hz=hz, cfg=shape)
        builder.add_ground_plane(cfg=shape)
        self.model = builder.finalize(device=device, requires_grad=True)
        self.solver = newton.solvers.SolverSemiImplicit(self.model)
        self.steps = round(scene.duration / scene.dt)
        self.states = [self.model.state(requires_grad=True) for _ in range(self.steps + 1)]
        self.control = self.model.control()
        # box on a plane: the corner contacts found once stay valid (their depth is
        # re-evaluated from the pose at every step), as in Newton's diffsim examples
        pipeline = newton.CollisionPipeline(self.model, requires_grad=True)
        self.contacts = pipeline.contacts()
        pipeline.collide(self.states[0], self.contacts)
        pts, w = face_sample_points(scene.face_radius, 9)
        self.face_points = wp.array(pts + np.array([0.0, 0.0, -hz]), dtype=wp.vec3, device=device)
        self.face_weights = wp.array(w, dtype=float, device=device)
        self.foot_body = wp.zeros((1, 1), dtype=wp.int32, device=device)
        self.force_n = wp.zeros((1, 1), dtype=float, device=device, requires_grad=True)
        self.params = gap_params_array(AdhesionConfig(f0=scene.f0, g0=scene.g0), device=device)
        self.heights = wp.zeros(self.steps + 1, dtype=float, device=device, requires_grad=True)
        self.q0 = self.states[0].body_q.numpy().copy()

    def run(self, g0: float, tape: wp.Tape | None = None) -> np.ndarray:
        """Simulate with gap scale ``g0``; returns the foot height [m] at every step."""
        s = self.scene
        self.params.assign(np.array([s.f0, g0, 0.376e-3]))
        self.states[0].body_q.assign(self.q0)
        self.states[0].body_qd.zero_()
        with tape if tape is not None else contextlib.nullcontext():
            for i in range(self.steps):
                st = self.states[i]
                st.clear_forces()
                face_wrench_wp(
                    st.body_q,
                    self.model.body_com,
                    self.foot_body,
                    self.face_points,
                    self.face_weights,
                    self.params,
                    st.body_f,
                    self.force_n,
                )
                wp.launch(
                    _ramp_pull, dim=1, inputs=[st.body_f, s.pull_rate, i * s.dt], device=self.device
                )
                wp.launch(_height, dim=1, inputs=[st.body_q, self.heights, i], device=self.device)
                self.solver.step(st, self.states[i + 1], self.control, self.contacts, s.dt)
            wp.launch(
                _height,
                dim=1,
                inputs=[self.states[-1].body_q, self.heights, self.steps],
                device=self.device,
            )
        return self.heights.numpy().copy()

    def gap(self, heights: np.ndarray) -> np.ndarray:
        return heights - self.scene.half[2]

    def detach_index(self, heights: np.ndarray) -> int:
        """First step whose face gap exceeds ``detach_gap`` (the crossing is inside [k-1, k])."""
        above = np.flatnonzero(self.gap(heights) > self.scene.detach_gap)
        if above.size == 0:
            raise RuntimeError("the foot did not detach: lengthen the ramp")
        return int(above[0])

    def detach_time(self, heights: np.ndarray) -> float:
        """Linear interpolation of the crossing of ``detach_gap``."""
        k = self.detach_index(heights)
        g = self.gap(heights)
        frac = (self.scene.detach_gap - g[k - 1]) / (g[k] - g[k - 1])
        return (k - 1 + frac) * self.scene.dt


def main(scene: PullOff = PullOff(), rel_step: float = 0.003, verbose: bool = True) -> dict:
    """Tape gradients of the final height and the detachment time w.r.t. g0 vs central
    differences (g0 +- ``rel_step`` g0). Returns the numbers (SI units)."""
    with contextlib.suppress(AttributeError):
        wp.config.log_level = wp.LOG_WARNING
    wp.config.quiet = True
    t_start = time.perf_counter()
    sim = Simulation(scene)
    tape = wp.Tape()
    z = sim.run(scene.g0, tape)
    n = sim.steps
    k = sim.detach_index(z)
    # one backward pass per output: the seed selects the final height, then z[k-1] and z[k]
    grads = {}
    for name, idx in (("final", n), ("before", k - 1), ("after", k)):
        seed = np.zeros(n + 1, np.float32)
        seed[idx] = 1.0
        tape.backward(grads={sim.heights: wp.array(seed, dtype=float, device=sim.device)})
        grads[name] = float(sim.params.grad.numpy()[1])
        tape.zero()
    t_det = sim.detach_time(z)
    # detachment time t* solves gap(t*) = detach_gap on the interpolated segment [k-1, k]:
    # d t*/d g0 = -(d gap/d g0 at t*) / (d gap/d t), both interpolated on that segment
    g = sim.gap(z)
    frac = (scene.detach_gap - g[k - 1]) / (g[k] - g[k - 1])
    dgap_dg0 = (1 - frac) * grads["before"] + frac * grads["after"]
    dt_dg0 = -dgap_dg0 / ((g[k] - g[k - 1]) / scene.dt)

    h = rel_step * scene.g0
    z_up, z_dn = sim.run(scene.g0 + h), sim.run(scene.g0 - h)
    fd_final = (z_up[-1] - z_dn[-1]) / (2 * h)
    fd_t = (sim.detach_time(z_up) - sim.detach_time(z_dn)) / (2 * h)
    out = {
        "steps": n,
        "dt": scene.dt,
        "final_height_m": float(z[-1]),
        "detach_time_s": float(t_det),
        "dfinal_dg0_tape": grads["final"],
        "dfinal_dg0_fd": float(fd_final),
        "dtdetach_dg0_tape": float(dt_dg0),
        "dtdetach_dg0_fd": float(fd_t),
        "wall_s": time.perf_counter() - t_start,
    }
    if verbose:
        print(
            f"pull-off: {n} steps of {1e6 * scene.dt:.0f} us, g0 = {1e3 * scene.g0:.3f} mm, "
            f"ramp {scene.pull_rate / 1e3:.0f} kN/s"
        )
        print(
            f"  detachment (gap > {1e3 * scene.detach_gap:.0f} mm) at "
            f"{1e3 * t_det:.3f} ms, height at {1e3 * scene.duration:.0f} ms "
            f"{1e3 * z[-1]:.3f} mm"
        )
        print(
            f"  d height / d g0: tape {out['dfinal_dg0_tape']:.4f}, finite difference "
            f"{out['dfinal_dg0_fd']:.4f} (m/m)"
        )
        print(
            f"  d t_detach / d g0: tape {out['dtdetach_dg0_tape']:.4f}, finite difference "
            f"{out['dtdetach_dg0_fd']:.4f} (s/m)"
        )
        print(f"  wall time {out['wall_s']:.1f} s")
    return out


if __name__ == "__main__":
    res = main()
    for key in ("dfinal_dg0", "dtdetach_dg0"):
        tape, fd = res[f"{key}_tape"], res[f"{key}_fd"]
        if not abs(tape - fd) <= 0.02 * abs(fd):
            raise SystemExit(f"{key}: tape {tape:.5g} and finite difference {fd:.5g} disagree")
