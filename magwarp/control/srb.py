"""Convex single-rigid-body MPC (Di Carlo et al. 2018) with assumed magnetic adhesion.

State x = [Theta (roll, pitch, yaw), p (COM), omega, v (COM)] in the surface frame plus the
constant 1 whose column carries gravity, so any wall angle is just a rotated g.
Linearised about the current yaw (roll, pitch ~ 0 in the surface frame, which is the
operating point on a floor, wall or ceiling alike):

    Theta' = Rz(psi)^T omega,   p' = v,   omega' = I_w^-1 sum_i r_i x f_i,   v' = sum_i f_i / m + g

with I_w = R I_body R^T at the current attitude and r_i = foot_i - COM along the reference.
Zero-order hold over the MPC step h is exact here because the continuous A is nilpotent:
A_d = I + A h and B_d = B h + A B h^2 / 2 (gravity enters through the affine column).

The QP (one per world) keeps the predicted states and the forces as variables (sparse
formulation, x_1..x_N then u_0..u_{N-1}); the affine state is eliminated into the
right-hand side of the dynamics equalities. Cost: sum_k ||x_k - x_ref,k||^2_Q + ||u_k||^2_R.
Per foot and step, with the assumed adhesion F_hat (every stance foot is taken to be
attached: the controller has no attachment feedback):

    -(F_hat - margin) <= f_n <= f_max,   |f_x|, |f_y| <= mu (f_n + F_hat)

and a swing foot gets the same six rows with zero bounds, i.e. f = 0: the constraint
matrix never changes, only its bounds. Solved with OSQP through qpsolvers, warm-started
with the previous solution shifted by one step.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass

import numpy as np

from magwarp.control.kinematics import rot_z, skew
from magwarp.errors import require_extra

MPC_MODULES = ("scipy.sparse", "qpsolvers", "osqp")
"""What the MPC needs beyond the core install (the ``mpc`` extra)."""

try:
    import scipy.sparse as sp
except ImportError:  # a MissingExtraError names the extra (one line from the CLI)
    require_extra("mpc", "the MPC baseline", *MPC_MODULES)
    raise

NX = 12
"""State size without the affine 1."""
NU = 12
"""Four foot forces."""
ROWS_PER_FOOT = 6


@dataclass(frozen=True)
class SRBParams:
    """Physical model and QP settings of the MPC."""

    mass: float
    inertia_body: tuple[tuple[float, float, float], ...]
    """Composite inertia about the COM in the base frame [kg m^2]."""
    horizon: int = 10
    dt: float = 0.02
    q_weights: tuple[float, ...] = (
        20.0, 20.0, 10.0,  # roll, pitch, yaw
        1.0, 1.0, 200.0,  # COM x, y, z (z = distance from the surface)
        0.5, 0.5, 2.0,  # angular velocity
        20.0, 20.0, 1.0,  # COM velocity
    )  # fmt: skip
    r_weight: float = 1e-4
    r_delta: float = 3e-3
    """Weight of the force rate ||u_k - u_{k-1}||^2 (from the force applied last): the
    magnets hold a slowly changing load far better than a step (docs/mpc.md)."""
    mu: float = 0.3
    """Assumed foot friction (the env draws 0.3-0.5; the lowest is assumed)."""
    adhesion_force: float = 697.0
    """Assumed holding force F_hat per stance foot [N] (perfect adhesion)."""
    adhesion_margin: float = 600.0
    """f_n >= -(F_hat - margin): how hard a stance leg may pull on its magnet [N]."""
    f_max: float = 250.0
    """Largest push along the normal [N]."""
    eps_abs: float = 1e-3
    eps_rel: float = 1e-3
    max_iter: int = 400
    force_unit: float = 100.0
    state_unit: float = 0.3
    """The QP's variables are forces / force_unit and states / state_unit: OSQP's own
    equilibration leaves the raw problem badly scaled (first-step force errors up to ~18 N
    at the tolerance above; < 0.5 N with these units, docs/mpc.md)."""


def discrete_dynamics(
    params: SRBParams, yaw: np.ndarray, inertia_w_inv: np.ndarray, r: np.ndarray,
    gravity: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
    """Batched discrete model over the horizon.

    Args:
        yaw: (W,) linearisation yaw [rad]; inertia_w_inv: (W, 3, 3) world inverse inertia.
        r: (W, N, 4, 3) foot positions relative to the COM at each step [m].
        gravity: (W, 3) [m/s^2].

    Returns:
        A_d (W, 12, 12), B_d (W, N, 12, 12), c_d (W, 12): x+ = A_d x + B_d u + c_d, where
        c_d is the affine (gravity) column of the 13-state model.
    """
    h, m = params.dt, params.mass
    W, N = r.shape[0], r.shape[1]
    rz_t = np.swapaxes(rot_z(yaw), -1, -2)
    eye3 = np.eye(3)
    a_c = np.zeros((W, NX, NX))
    a_c[:, 0:3, 6:9] = rz_t
    a_c[:, 3:6, 9:12] = eye3
    b_c = np.zeros((W, N, NX, NU))
    b_c[:, :, 6:9, :] = np.einsum("wij,wnfjk->wnifk", inertia_w_inv, skew(r)).reshape(
        W, N, 3, NU
    )
    b_c[:, :, 9:12, :] = np.tile(eye3 / m, (1, 4))
    a_d = np.eye(NX) + a_c * h
    b_d = b_c * h + np.einsum("wij,wnjk->wnik", a_c, b_c) * (0.5 * h * h)
    c_d = np.zeros((W, NX))
    c_d[:, 9:12] = gravity * h
    c_d[:, 3:6] = gravity * (0.5 * h * h)
    return a_d, b_d, c_d


def _csc_pattern(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(gather index into a row-major flattening, indices, indptr) of a CSC pattern."""
    cols, rows = np.nonzero(mask.T)  # column-major order = CSC order
    gather = rows * mask.shape[1] + cols
    indptr = np.concatenate([[0], np.cumsum(mask.sum(axis=0))])
    return gather, rows.astype(np.int32), indptr.astype(np.int32)


class SRBMPC:
    """The QPs of W worlds with a fixed sparsity pattern, solved one world at a time."""

    def __init__(self, params: SRBParams, num_worlds: int):
        require_extra("mpc", "the MPC baseline", *MPC_MODULES)  # qpsolvers is imported late
        self.p = params
        self.W = W = int(num_worlds)
        N = params.horizon
        self.N = N
        self.n = (NX + NU) * N
        self.inertia_body = np.asarray(params.inertia_body, dtype=np.float64)
        # P: diagonal, fixed
        q = np.asarray(params.q_weights, dtype=np.float64)
        if q.shape != (NX,):
            raise ValueError(f"q_weights needs {NX} values, got {q.shape[0]}")
        self.q_diag = np.tile(q, N)
        self.unit = np.concatenate([np.full(NX * N, params.state_unit),
                                    np.full(NU * N, params.force_unit)])  # fmt: skip
        diag = np.concatenate([self.q_diag, np.full(NU * N, params.r_weight)])
        # force-rate cost r_delta sum_k ||u_k - u_{k-1}||^2 (u_{-1}: the force applied last)
        rd = params.r_delta
        main = np.full(N, 2.0)
        main[-1] = 1.0
        dd = sp.diags([np.repeat(main, NU), -np.ones(NU * (N - 1)), -np.ones(NU * (N - 1))],
                      [0, NU, -NU])  # fmt: skip
        p_full = sp.diags(2.0 * diag) + sp.block_diag([sp.csc_matrix((NX * N, NX * N)),
                                                       2.0 * rd * dd])  # fmt: skip
        scale = sp.diags(self.unit)
        self.P = sp.triu(scale @ p_full @ scale, format="csc")
        # dynamics equality pattern: x_{k+1} - A_d x_k - B_k u_k = c_d
        mask = np.zeros((NX * N, self.n), dtype=bool)
        a_pat = np.eye(NX, dtype=bool)
        a_pat[0:3, 6:9] = True
        a_pat[3:6, 9:12] = True
        b_pat = np.zeros((NX, NU), dtype=bool)
        b_pat[0:3, :] = True
        b_pat[6:9, :] = True
        b_pat[3:6, :] = np.tile(np.eye(3, dtype=bool), (1, 4))
        b_pat[9:12, :] = np.tile(np.eye(3, dtype=bool), (1, 4))
        for k in range(N):
            rs = slice(NX * k, NX * (k + 1))
            mask[rs, NX * k : NX * (k + 1)] |= np.eye(NX, dtype=bool)
            if k > 0:
                mask[rs, NX * (k - 1) : NX * k] |= a_pat
            mask[rs, NX * N + NU * k : NX * N + NU * (k + 1)] |= b_pat
        self._a_gather, self._a_indices, self._a_indptr = _csc_pattern(mask)
        self._a_shape = mask.shape
        cols = np.repeat(np.arange(self.n), np.diff(self._a_indptr))
        self._a_unit = self.unit[cols]
        # friction / normal rows, fixed (only the bounds change with the schedule)
        mu = params.mu
        rows = np.array([[1, 0, -mu], [-1, 0, -mu], [0, 1, -mu], [0, -1, -mu], [0, 0, 1],
                         [0, 0, -1]], dtype=np.float64)  # fmt: skip
        block = sp.block_diag([rows] * (4 * N))
        G = sp.hstack([sp.csc_matrix((block.shape[0], NX * N)), block], format="csc")
        self.G = (G @ sp.diags(self.unit)).tocsc()
        self.z_prev = np.zeros((W, self.n))
        self.u_applied = np.zeros((W, NU))
        """The force of every world's last step (the force-rate cost's reference)."""
        self.has_prev = np.zeros(W, dtype=bool)
        self.solve_times: list[float] = []
        self.iterations: list[int] = []
        self.status_counts: dict[str, int] = {}
        self.failures = 0

    def reset(self, mask: np.ndarray) -> None:
        """Forget the warm start of the worlds in ``mask`` (W,) bool."""
        self.has_prev[mask] = False
        self.z_prev[mask] = 0.0
        self.u_applied[mask] = 0.0

    def inertia_world_inv(self, rot: np.ndarray) -> np.ndarray:
        """(W, 3, 3) inverse inertia in the surface frame for base rotations ``rot``."""
        i_w = rot @ self.inertia_body @ np.swapaxes(rot, -1, -2)
        return np.linalg.inv(i_w)

    def foot_bounds(
        self, stance: np.ndarray, since: np.ndarray, seat_time: float, ramp_time: float,
        seat_force: float = 0.0, no_pull: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
        """(lo, hi, adhesion) per foot and step from the schedule, each (W, N, 4) [N].

        ``since`` (W, N, 4): time since the foot's scheduled touchdown [s]. Stance:
        ``-(F_hat - margin) <= f_n <= f_max``, adhesion F_hat in the friction cone. Seating
        (``since < seat_time``): no adhesion is assumed yet (``f_n >= seat_force``,
        friction from the push alone), so a magnet still closing its last fraction of a
        millimetre is neither pulled nor sheared; then the allowed pull grows linearly
        over ``ramp_time``. ``no_pull`` (W, N) (the first steps of an episode, while the
        placed magnets seat): ``f_n >= 0``. Swing: all zero (f = 0).
        """
        p = self.p
        st = stance.astype(np.float64)
        seat = (since < seat_time) & stance
        ramp = np.clip((since - seat_time) / max(ramp_time, 1e-9), 0.0, 1.0)
        lo = np.where(seat, seat_force, -(p.adhesion_force - p.adhesion_margin) * ramp)
        if no_pull is not None:
            lo = np.where(no_pull[..., None], np.maximum(lo, 0.0), lo)
        adh = np.where(seat, 0.0, p.adhesion_force)
        return lo * st, p.f_max * st, adh * st

    def solve(
        self, x0: np.ndarray, x_ref: np.ndarray, rot: np.ndarray, r: np.ndarray,
        bounds: tuple[np.ndarray, np.ndarray, np.ndarray], gravity: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
        """Forces of every world.

        Args:
            x0: (W, 12) current state; x_ref: (W, N, 12) reference at steps 1..N.
            rot: (W, 3, 3) base rotation (surface frame); yaw is taken from it.
            r: (W, N, 4, 3) foot position minus reference COM at step k [m].
            bounds: (lo, hi, adhesion) of :meth:`foot_bounds`.
            gravity: (W, 3).

        Returns:
            forces (W, N, 4, 3) (the plan; the first step is applied) and ok (W,) bool
            (False where OSQP gave no usable solution and the previous plan was reused).
        """
        import qpsolvers

        W, N = self.W, self.N
        yaw = np.arctan2(rot[:, 1, 0], rot[:, 0, 0])
        a_d, b_d, c_d = discrete_dynamics(self.p, yaw, self.inertia_world_inv(rot), r, gravity)
        # dense equality blocks, gathered into the fixed CSC pattern
        aeq = np.zeros((W, NX * N, self.n))
        beq = np.repeat(c_d[:, None, :], N, axis=1)
        beq[:, 0] += np.einsum("wij,wj->wi", a_d, x0)
        for k in range(N):
            rs = slice(NX * k, NX * (k + 1))
            aeq[:, rs, NX * k : NX * (k + 1)] = np.eye(NX)
            if k > 0:
                aeq[:, rs, NX * (k - 1) : NX * k] = -a_d
            aeq[:, rs, NX * N + NU * k : NX * N + NU * (k + 1)] = -b_d[:, k]
        a_vals = aeq.reshape(W, -1)[:, self._a_gather] * self._a_unit
        beq = beq.reshape(W, -1)
        qvec = -2.0 * self.q_diag * x_ref.reshape(W, -1)
        qu = np.zeros((W, NU * N))
        qu[:, :NU] = -2.0 * self.p.r_delta * self.u_applied
        qvec = np.concatenate([qvec, qu], axis=1) * self.unit
        lo, hi, adh = bounds
        mu_adh = self.p.mu * adh
        h = np.stack([mu_adh, mu_adh, mu_adh, mu_adh, hi, -lo], axis=-1).reshape(W, -1)
        out = np.empty((W, self.n))
        ok = np.ones(W, dtype=bool)
        settings = {"eps_abs": self.p.eps_abs, "eps_rel": self.p.eps_rel,
                    "max_iter": self.p.max_iter, "polish": False}  # fmt: skip
        for w in range(W):
            A = sp.csc_matrix((a_vals[w], self._a_indices, self._a_indptr), shape=self._a_shape)
            init = self._shifted(w) / self.unit if self.has_prev[w] else None
            problem = qpsolvers.Problem(self.P, qvec[w], self.G, h[w], A, beq[w])
            t0 = time.perf_counter()
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                sol = qpsolvers.solve_problem(problem, solver="osqp", initvals=init, **settings)
            self.solve_times.append(time.perf_counter() - t0)
            info = sol.extras.get("info") if sol.extras else None
            status = str(getattr(info, "status", "unknown"))
            self.status_counts[status] = self.status_counts.get(status, 0) + 1
            if info is not None:
                self.iterations.append(int(getattr(info, "iter", 0)))
            x = None if sol.x is None else sol.x * self.unit
            if x is None or not np.all(np.isfinite(x)):
                self.failures += 1
                ok[w] = False
                x = self._shifted(w)
            out[w] = x
        self.z_prev[:] = out
        self.has_prev[:] = True
        forces = out[:, NX * N :].reshape(W, N, 4, 3)
        return forces, ok

    def _shifted(self, w: int) -> np.ndarray:
        N = self.N
        z = self.z_prev[w]
        xs = z[: NX * N].reshape(N, NX)
        us = z[NX * N :].reshape(N, NU)
        xs = np.concatenate([xs[1:], xs[-1:]])
        us = np.concatenate([us[1:], us[-1:]])
        return np.concatenate([xs.ravel(), us.ravel()])

    def stats(self) -> dict[str, float | int | dict[str, int]]:
        """Solve-time statistics [ms] over every QP solved so far (one per world and step)."""
        t = np.asarray(self.solve_times) * 1e3
        it = np.asarray(self.iterations) if self.iterations else np.zeros(1)
        if t.size == 0:
            return {"qp_count": 0}
        return {
            "qp_count": int(t.size),
            "solve_ms_median": float(np.median(t)),
            "solve_ms_p99": float(np.percentile(t, 99)),
            "solve_ms_mean": float(t.mean()),
            "solve_ms_max": float(t.max()),
            "iterations_median": float(np.median(it)),
            "iterations_p99": float(np.percentile(it, 99)),
            "failures": int(self.failures),
            "status": dict(sorted(self.status_counts.items())),
        }
