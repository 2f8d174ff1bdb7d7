"""EPM adhesion model in Warp: air-gap law, multi-point face, attachment state machine.

The NumPy twin with identical semantics is ``magwarp.kernels.reference.adhesion``; the
model and every chosen number are described in docs/adhesion.md, its gradients in
docs/differentiable.md.

Per physics step and foot (one thread per (world, foot)), two launches:
1. the state machine (float32, discrete): (a) face sample points -> per-point gaps, min
   gap, tilt, flush and contact flags; (b) touchdown (armed and in contact) -> draw
   ``u < Prob_attach``; (c) min gap above the lift-off height re-arms the draw; (d) EPM
   command (sim or hardware rule); (e) switching lag; writes ``attached``;
2. the face force (f): the attached foot's magnetic wrench is added to ``body_f``.

The continuous pieces -- the gap law and the face force/torque -- are generic over the
float type (float32 for the env, float64 for gradient checks and fitting) and
differentiable under ``wp.Tape`` w.r.t. poses, velocities, masses, face points, weights
and the gap-law parameters (``params = [f0, g0, lam]`` as a device array).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import warp as wp

from .reference.adhesion import (
    ALIGN_BINARY,
    LAW_EXPONENTIAL,
    LAW_RELUCTANCE,
    MODE_IDEAL,
    MODE_REALISTIC,
    RULE_HARDWARE,
    STATE_FIELDS,
    TIMER_EPS,
    AdhesionConfig,
)

__all__ = [
    "AdhesionState",
    "adhesion_reset",
    "adhesion_step",
    "face_wrench_wp",
    "gap_force_params_wp",
    "gap_force_wp",
    "gap_params_array",
    "rim_poses_wp",
    "scale_points_wp",
]

_FLOATS = (wp.float32, wp.float64)
_VEC3 = {wp.float32: wp.vec3f, wp.float64: wp.vec3d}
_VEC4 = {wp.float32: wp.vec4f, wp.float64: wp.vec4d}
_XFORM = {wp.float32: wp.transformf, wp.float64: wp.transformd}
_SPATIAL = {wp.float32: wp.spatial_vectorf, wp.float64: wp.spatial_vectord}


def _scalar_of(arr: wp.array) -> type:
    """float32 or float64: the scalar type of a Warp array's dtype."""
    for s in _FLOATS:
        if arr.dtype in (s, _VEC3[s], _VEC4[s], _XFORM[s], _SPATIAL[s]):
            return s
    raise TypeError(f"expected a float32 or float64 array, got dtype {arr.dtype}")


# ----------------------------------------------------------------------------- gap law


@wp.func
def _gap_force_reluctance(gap: Any, f0: Any, g0: Any):
    s = type(gap)(1.0) + wp.max(gap, type(gap)(0.0)) / g0
    return f0 / (s * s)


@wp.func
def _gap_force_exponential(gap: Any, f0: Any, lam: Any):
    return f0 * wp.exp(-wp.max(gap, type(gap)(0.0)) / lam)


@wp.func
def _gap_force(gap: Any, f0: Any, g0: Any, lam: Any, law: int):
    if law == LAW_EXPONENTIAL:
        return _gap_force_exponential(gap, f0, lam)
    return _gap_force_reluctance(gap, f0, g0)


@wp.func
def _law_params(params: wp.array(dtype=Any), use_params: int, f0: Any, g0: Any, lam: Any):
    """(f0, g0, lam) from the device array when ``use_params`` else the scalars."""
    if use_params != 0:
        return params[0], params[1], params[2]
    return f0, g0, lam


@wp.kernel
def _gap_force_kernel(
    gaps: wp.array(dtype=Any),
    params: wp.array(dtype=Any),
    use_params: int,
    f0: Any,
    g0: Any,
    lam: Any,
    law: int,
    out: wp.array(dtype=Any),
):
    i = wp.tid()
    pf0, pg0, plam = _law_params(params, use_params, f0, g0, lam)
    out[i] = _gap_force(gaps[i], pf0, pg0, plam, law)


_GAP_KERNEL = {
    s: wp.overload(
        _gap_force_kernel,
        {
            "gaps": wp.array(dtype=s),
            "params": wp.array(dtype=s),
            "f0": s,
            "g0": s,
            "lam": s,
            "out": wp.array(dtype=s),
        },
    )
    for s in _FLOATS
}


def gap_force_wp(
    gaps: wp.array,
    out: wp.array,
    f0: float = 697.0,
    g0: float = 0.36e-3,
    law: int = LAW_RELUCTANCE,
    lam: float = 0.376e-3,
) -> None:
    """Elementwise holding force ``out[i] = F(gaps[i])`` [N] for gaps [m].

    ``law`` is LAW_RELUCTANCE (F0/(1+g/g0)^2) or LAW_EXPONENTIAL (F0 exp(-g/lam)); the gap
    is clamped at 0 (gradient 0 for g < 0). ``gaps`` and ``out`` are float32 or float64
    arrays of one type. Differentiable w.r.t. ``gaps`` under ``wp.Tape``.
    """
    s = _scalar_of(gaps)
    wp.launch(
        _GAP_KERNEL[s],
        dim=gaps.shape[0],
        inputs=[gaps, None, 0, float(f0), float(g0), float(lam), int(law)],
        outputs=[out],
        device=gaps.device,
    )


def gap_force_params_wp(
    gaps: wp.array, params: wp.array, out: wp.array, law: int = LAW_RELUCTANCE
) -> None:
    """Like :func:`gap_force_wp` with ``params = [f0 N, g0 m, lam m]`` in a device array (3,).

    Differentiable w.r.t. both ``gaps`` and ``params`` (e.g. to fit a measured curve);
    float32 or float64, one type for all three arrays.
    """
    s = _scalar_of(gaps)
    wp.launch(
        _GAP_KERNEL[s],
        dim=gaps.shape[0],
        inputs=[gaps, params, 1, 0.0, 0.0, 0.0, int(law)],
        outputs=[out],
        device=gaps.device,
    )


def gap_params_array(
    cfg: AdhesionConfig | None = None,
    dtype: type = wp.float32,
    device=None,
    requires_grad: bool = True,
) -> wp.array:
    """A fresh device array ``[f0, g0, lam]`` (3,) from ``cfg`` (default AdhesionConfig()).

    Pass it as ``params`` to :func:`gap_force_params_wp`, :func:`face_wrench_wp` or
    :func:`adhesion_step` to get gradients w.r.t. the gap-law parameters.
    """
    c = AdhesionConfig() if cfg is None else cfg
    return wp.array(
        np.array([c.f0, c.g0, c.lam]), dtype=dtype, device=device, requires_grad=requires_grad
    )


# ------------------------------------------------------------------------- face force


@wp.func
def _in_patch(
    p: Any, w: int, patches: wp.array(dtype=Any), patch_world: wp.array(dtype=wp.int32)
) -> int:
    """1 if world ``w``'s point ``p`` lies in a patch (closed rectangle) shared or of ``w``."""
    # a function with early returns, not a flag mutated inside the dynamic loop: Warp's
    # reverse pass of such a loop would not see the overwrite
    for j in range(patch_world.shape[0]):
        r = patches[j]
        pw = patch_world[j]
        in_rect = p[0] >= r[0] and p[0] <= r[2] and p[1] >= r[1] and p[1] <= r[3]
        if (pw < 0 or pw == w) and in_rect:
            return 1
    return 0


@wp.kernel
def _face_force_kernel(
    body_q: wp.array(dtype=Any),
    body_com: wp.array(dtype=Any),
    foot_body: wp.array2d(dtype=wp.int32),
    face_points: wp.array(dtype=Any),
    face_weights: wp.array(dtype=Any),
    params: wp.array(dtype=Any),
    use_params: int,
    f0: Any,
    g0: Any,
    lam: Any,
    law: int,
    mode: int,
    alignment: int,
    use_active: int,
    active: wp.array2d(dtype=wp.int32),
    use_enabled: int,
    enabled: wp.array(dtype=wp.int32),
    contact: wp.array2d(dtype=wp.int32),
    flush: wp.array2d(dtype=wp.int32),
    patches: wp.array(dtype=Any),
    patch_world: wp.array(dtype=wp.int32),
    approach_limit: int,
    approach_allowance: Any,
    dt: Any,
    body_qd: wp.array(dtype=Any),
    body_mass: wp.array(dtype=Any),
    body_f: wp.array(dtype=Any),
    force_out: wp.array2d(dtype=Any),
):
    w, i = wp.tid()
    zero = type(f0)(0.0)
    apply = True
    if use_active != 0:
        apply = active[w, i] == 1
    if use_enabled != 0:
        apply = apply and enabled[w] != 0
    f_n = zero
    if apply:
        pf0, pg0, plam = _law_params(params, use_params, f0, g0, lam)
        b = foot_body[w, i]
        X = body_q[b]
        com_w = wp.transform_point(X, body_com[b])
        f_tot = type(com_w)()
        t_tot = type(com_w)()
        v_com = type(com_w)()
        omega = type(com_w)()
        m_foot = zero
        if approach_limit != 0:
            v_com = wp.spatial_top(body_qd[b])
            omega = wp.spatial_bottom(body_qd[b])
            m_foot = body_mass[b]
        # f_tot, t_tot, f_n are linear sums: the reverse pass of this dynamic loop needs
        # no carried values, so it is exact (docs/differentiable.md, Warp pitfalls)
        for k in range(face_points.shape[0]):
            p = wp.transform_point(X, face_points[k])
            wk = face_weights[k]
            mag = zero
            if mode == MODE_IDEAL:
                if contact[w, i] == 1:
                    mag = pf0 * wk
            elif alignment == ALIGN_BINARY:
                if flush[w, i] == 1:
                    mag = pf0 * wk
            else:
                mag = wk * _gap_force(p[2], pf0, pg0, plam, law)
            # approach_limit 1: every raised point; 2: only while the foot touches nowhere
            if approach_limit != 0 and p[2] > zero and (approach_limit == 1 or contact[w, i] == 0):
                # speculative bound: no more pull than closes this point's gap in one step
                closing = -(v_com + wp.cross(omega, p - com_w))[2]
                cap = wk * m_foot * ((p[2] + approach_allowance) / dt - closing) / dt
                mag = wp.min(mag, wp.max(cap, zero))
            if _in_patch(p, w, patches, patch_world) != 0:
                mag = zero
            f = type(p)(zero, zero, -mag)
            f_tot = f_tot + f
            t_tot = t_tot + wp.cross(p - com_w, f)
            f_n = f_n + mag
        wrench = wp.vector(f_tot[0], f_tot[1], f_tot[2], t_tot[0], t_tot[1], t_tot[2])
        wp.atomic_add(body_f, b, wrench)
    force_out[w, i] = f_n


_FACE_KERNEL = {
    s: wp.overload(
        _face_force_kernel,
        {
            "body_q": wp.array(dtype=_XFORM[s]),
            "body_com": wp.array(dtype=_VEC3[s]),
            "face_points": wp.array(dtype=_VEC3[s]),
            "face_weights": wp.array(dtype=s),
            "params": wp.array(dtype=s),
            "f0": s,
            "g0": s,
            "lam": s,
            "patches": wp.array(dtype=_VEC4[s]),
            "approach_allowance": s,
            "dt": s,
            "body_qd": wp.array(dtype=_SPATIAL[s]),
            "body_mass": wp.array(dtype=s),
            "body_f": wp.array(dtype=_SPATIAL[s]),
            "force_out": wp.array2d(dtype=s),
        },
    )
    for s in _FLOATS
}


def face_wrench_wp(
    body_q: wp.array,
    body_com: wp.array,
    foot_body: wp.array,
    face_points: wp.array,
    face_weights: wp.array,
    params: wp.array,
    body_f: wp.array,
    force_n: wp.array,
    law: int = LAW_RELUCTANCE,
    active: wp.array | None = None,
) -> None:
    """Gap-law wrench of multi-point faces, differentiable (step (f) of the realistic model).

    For every (row, foot) of ``foot_body`` (int32 (W, F), any F) with ``active`` != 0 (all
    when None): each face point k at world height z_k pulls ``w_k F(z_k)`` along -z at its
    world position; the foot's wrench (sum f, sum (p_k - com_world) x f) is ADDED to
    ``body_f[foot_body]`` (spatial_vector, world frame about the COM, Newton convention) and
    the total pull is written to ``force_n`` (W, F).

    All float arrays share one scalar type, float32 (the env's) or float64:
    ``body_q`` (B,) transforms, ``body_com`` (B,) vec3 [m], ``face_points`` (K,) vec3 in the
    foot body frame [m], ``face_weights`` (K,), ``params`` = [f0 N, g0 m, lam m] (3,).
    Differentiable under ``wp.Tape`` w.r.t. body_q, body_com, face_points, face_weights and
    params. No patches, no approach cap, no ideal/binary modes: :func:`adhesion_step` runs
    the same kernel with those.
    """
    s = _scalar_of(body_q)
    wp.launch(
        _FACE_KERNEL[s],
        dim=foot_body.shape,
        inputs=[
            body_q,
            body_com,
            foot_body,
            face_points,
            face_weights,
            params,
            1,
            0.0,
            0.0,
            0.0,
            int(law),
            MODE_REALISTIC,
            0,
            int(active is not None),
            active,
            0,
            None,
            None,
            None,
            None,
            None,
            0,
            0.0,
            1.0,
            None,
            None,
        ],
        outputs=[body_f, force_n],
        device=body_q.device,
    )


@wp.kernel
def _scale_points_kernel(
    unit_points: wp.array(dtype=Any), radius: wp.array(dtype=Any), out: wp.array(dtype=Any)
):
    k = wp.tid()
    out[k] = unit_points[k] * radius[0]


@wp.kernel
def _rim_poses_kernel(
    gaps: wp.array(dtype=Any),
    tilts: wp.array(dtype=Any),
    radius: wp.array(dtype=Any),
    body_q: wp.array(dtype=Any),
):
    i = wp.tid()
    half = tilts[i] * type(radius[0])(0.5)
    zero = type(half)(0.0)
    q = wp.quaternion(zero, wp.sin(half), zero, wp.cos(half))
    pos = wp.vector(zero, zero, gaps[i] + radius[0] * wp.sin(tilts[i]))
    body_q[i] = wp.transformation(pos, q)


def _overloads(kernel, arrays: dict[str, dict]) -> dict:
    return {
        s: wp.overload(kernel, {n: wp.array(dtype=t[s]) for n, t in arrays.items()})
        for s in _FLOATS
    }


_SCALAR = {s: s for s in _FLOATS}
_SCALE_KERNEL = _overloads(
    _scale_points_kernel, {"unit_points": _VEC3, "radius": _SCALAR, "out": _VEC3}
)
_RIM_KERNEL = _overloads(
    _rim_poses_kernel, {"gaps": _SCALAR, "tilts": _SCALAR, "radius": _SCALAR, "body_q": _XFORM}
)


def scale_points_wp(unit_points: wp.array, radius: wp.array, out: wp.array) -> None:
    """``out[k] = radius[0] * unit_points[k]`` (vec3): face points of a disc of radius
    ``radius[0]`` [m] from those of the unit disc; differentiable w.r.t. ``radius``."""
    s = _scalar_of(radius)
    wp.launch(
        _SCALE_KERNEL[s],
        dim=unit_points.shape[0],
        inputs=[unit_points, radius],
        outputs=[out],
        device=radius.device,
    )


def rim_poses_wp(gaps: wp.array, tilts: wp.array, radius: wp.array, body_q: wp.array) -> None:
    """Face-frame poses of a disc face of radius ``radius[0]`` tilted by ``tilts[i]`` [rad]
    about y with its lowest rim point ``gaps[i]`` [m] above z = 0 (a bench pull test on a
    wedge). Face frame as in ``face_sample_points`` (normal -z); differentiable w.r.t.
    gaps, tilts and radius."""
    s = _scalar_of(radius)
    wp.launch(
        _RIM_KERNEL[s],
        dim=gaps.shape[0],
        inputs=[gaps, tilts, radius],
        outputs=[body_q],
        device=radius.device,
    )


# ------------------------------------------------------------------------ state machine

_WP_DTYPES = {np.int32: wp.int32, np.float32: wp.float32}


class AdhesionState:
    """Per-foot adhesion state and outputs: Warp arrays of shape (W, 4).

    State: ``epm_on`` (EPM actually on, after the switching lag), ``epm_cmd`` (commanded),
    ``switch_timer`` [s] (time the command has differed from the state), ``draw_ok``
    (last touchdown draw succeeded), ``armed`` (next touchdown draws), ``low_contact_timer``
    [s] (time c~ has been below threshold), ``failed_count`` (failed draws since reset).
    Per-step events: ``failed_event``, ``touchdown_event``.
    Outputs: ``attached`` (epm_on and draw_ok), ``contact`` (min point gap <= contact_tol),
    ``flush`` (every point within contact_tol), ``force_n`` [N] (total magnetic normal
    force applied this step), ``min_gap`` [m] (signed: negative = penetration), ``tilt``
    [rad] (face normal vs -z).
    """

    FIELDS = tuple(name for name, _ in STATE_FIELDS)
    GRAD_FIELDS = ("force_n", "min_gap", "tilt")
    """Continuous outputs that get ``requires_grad`` arrays with ``requires_grad=True``."""

    def __init__(self, num_worlds: int, device=None, requires_grad: bool = False):
        self.num_worlds = int(num_worlds)
        self.device = wp.get_device(device)
        for name, dt in STATE_FIELDS:
            arr = wp.zeros(
                (self.num_worlds, 4),
                dtype=_WP_DTYPES[dt],
                device=self.device,
                requires_grad=requires_grad and name in self.GRAD_FIELDS,
            )
            setattr(self, name, arr)
        self.armed.fill_(1)

    def numpy(self) -> dict[str, np.ndarray]:
        """Copy every field to the host (not for per-step use)."""
        # .copy(): on the CPU .numpy() is a view that the next step would overwrite
        return {name: getattr(self, name).numpy().copy() for name in self.FIELDS}

    def assign(self, values: dict[str, np.ndarray]) -> None:
        """Overwrite the fields present in ``values`` (host arrays of shape (W, 4))."""
        for name, dt in STATE_FIELDS:
            if name in values:
                getattr(self, name).assign(np.asarray(values[name], dtype=dt))


@wp.func
def _lowest_highest(X: wp.transform, face_points: wp.array(dtype=wp.vec3)):
    """Indices of the face points with the smallest and largest world z (first on ties)."""
    # dynamic loop variables need explicit constructors in Warp
    min_z = float(1.0e30)  # noqa: UP018
    max_z = float(-1.0e30)  # noqa: UP018
    k_lo = int(0)  # noqa: UP018, RUF046
    k_hi = int(0)  # noqa: UP018, RUF046
    for k in range(face_points.shape[0]):
        z = wp.transform_point(X, face_points[k])[2]
        if z < min_z:
            min_z = z
            k_lo = k
        if z > max_z:
            max_z = z
            k_hi = k
    return k_lo, k_hi


@wp.kernel
def _adhesion_state_kernel(
    body_q: wp.array(dtype=wp.transform),
    foot_body: wp.array2d(dtype=wp.int32),
    face_points: wp.array(dtype=wp.vec3),
    face_normal: wp.vec3,
    magnet_cmd: wp.array2d(dtype=float),
    contact_prob: wp.array2d(dtype=float),
    use_geometric_contact: int,
    uniforms: wp.array2d(dtype=float),
    prob_attach: wp.array(dtype=float),
    contact_tol: float,
    liftoff_height: float,
    switch_time: float,
    epm_rule: int,
    hw_release_time: float,
    activation_threshold: float,
    recognition_threshold: float,
    dt: float,
    epm_on: wp.array2d(dtype=wp.int32),
    epm_cmd: wp.array2d(dtype=wp.int32),
    switch_timer: wp.array2d(dtype=float),
    draw_ok: wp.array2d(dtype=wp.int32),
    armed: wp.array2d(dtype=wp.int32),
    low_contact_timer: wp.array2d(dtype=float),
    failed_event: wp.array2d(dtype=wp.int32),
    failed_count: wp.array2d(dtype=wp.int32),
    touchdown_event: wp.array2d(dtype=wp.int32),
    attached_out: wp.array2d(dtype=wp.int32),
    contact_out: wp.array2d(dtype=wp.int32),
    flush_out: wp.array2d(dtype=wp.int32),
    min_gap_out: wp.array2d(dtype=float),
    tilt_out: wp.array2d(dtype=float),
):
    w, i = wp.tid()
    X = body_q[foot_body[w, i]]

    # (a) geometry: lowest / highest point found in a function, their heights recomputed
    # here, so that min_gap stays differentiable (Warp's reverse pass does not restore
    # values carried out of a dynamic loop in the kernel body)
    k_lo, k_hi = _lowest_highest(X, face_points)
    min_z = wp.transform_point(X, face_points[k_lo])[2]
    max_z = wp.transform_point(X, face_points[k_hi])[2]
    n_w = wp.quat_rotate(wp.transform_get_rotation(X), face_normal)
    # atan2 keeps small tilts accurate in float32 (acos near 1 loses ~3e-4 rad); the
    # branch keeps the gradient finite (0) at exactly zero tilt, where sqrt' is infinite
    s2 = n_w[0] * n_w[0] + n_w[1] * n_w[1]
    tilt = float(0.0)  # noqa: UP018
    if s2 > 0.0:
        tilt = wp.atan2(wp.sqrt(s2), -n_w[2])
    elif n_w[2] > 0.0:
        tilt = wp.pi
    contact = 0
    if min_z <= contact_tol:
        contact = 1
    flush = 0
    if max_z <= contact_tol:
        flush = 1

    # (b) touchdown draw
    ok = draw_ok[w, i]
    arm = armed[w, i]
    failed = 0
    touchdown = 0
    if arm == 1 and contact == 1:
        touchdown = 1
        ok = 0
        if uniforms[w, i] < prob_attach[w]:
            ok = 1
        arm = 0
        if ok == 0:
            failed = 1
    # (c) lift-off re-arms
    if min_z > liftoff_height:
        arm = 1

    # (d) EPM command
    c_tilde = contact_prob[w, i]
    if use_geometric_contact != 0:
        c_tilde = float(contact)
    recog = c_tilde >= recognition_threshold
    act = magnet_cmd[w, i] >= activation_threshold
    lct = low_contact_timer[w, i]
    lct = wp.where(recog, 0.0, lct + dt)
    cmd = 0
    if recog and act and ok == 1:
        cmd = 1
    elif epm_rule == RULE_HARDWARE:
        cmd = epm_cmd[w, i]
        if (not act) or lct > hw_release_time + TIMER_EPS:
            cmd = 0

    # (e) switching lag
    on = epm_on[w, i]
    timer = switch_timer[w, i]
    if cmd != on:
        if timer >= switch_time - TIMER_EPS:
            on = cmd
            timer = 0.0
        else:
            timer = timer + dt
    else:
        timer = 0.0

    attached = 0
    if on == 1 and ok == 1:
        attached = 1

    epm_on[w, i] = on
    epm_cmd[w, i] = cmd
    switch_timer[w, i] = timer
    draw_ok[w, i] = ok
    armed[w, i] = arm
    low_contact_timer[w, i] = lct
    failed_event[w, i] = failed
    failed_count[w, i] = failed_count[w, i] + failed
    touchdown_event[w, i] = touchdown
    attached_out[w, i] = attached
    contact_out[w, i] = contact
    flush_out[w, i] = flush
    min_gap_out[w, i] = min_z
    tilt_out[w, i] = tilt


def adhesion_step(
    state: AdhesionState,
    cfg: AdhesionConfig,
    body_q: wp.array,
    body_com: wp.array,
    foot_body: wp.array,
    face_points: wp.array,
    face_weights: wp.array,
    face_normal: wp.vec3,
    magnet_cmd: wp.array,
    contact_prob: wp.array,
    use_geometric_contact: int,
    uniforms: wp.array,
    prob_attach: wp.array,
    enabled: wp.array,
    patches: wp.array,
    patch_world: wp.array,
    dt: float,
    body_f: wp.array,
    body_qd: wp.array | None = None,
    body_mass: wp.array | None = None,
    params: wp.array | None = None,
) -> None:
    """Advance the attachment state machine one physics step and add magnetic wrenches.

    Args:
        state: per-foot state (updated in place, outputs included).
        cfg: fixed model configuration (launch constants).
        body_q: (B,) world-local body transforms; body_com: (B,) COM in body frame [m].
        foot_body: (W, 4) int32 body index per foot (leg order RR, FR, RL, FL).
        face_points: (K,) vec3 face sample points in the foot body frame [m];
            face_weights: (K,) float32 weights summing to 1; face_normal: outward face
            normal in the foot body frame.
        magnet_cmd: (W, 4) a_magnet; contact_prob: (W, 4) c~ in [0, 1].
        use_geometric_contact: 1 = use this step's geometric contact flag as c~
            (controllers without an estimator), 0 = use ``contact_prob``.
        uniforms: (W, 4) draws in [0, 1), consumed only at touchdowns.
        prob_attach: (W,) Prob_attach; enabled: (W,) int32, 0 = no force (the state
            machine still runs and reports).
        patches: (P,) vec4 rectangles (x0, y0, x1, y1) [m] with no magnetic force;
            patch_world: (P,) int32 world index, -1 = all worlds. P may be 0.
        dt: physics step [s].
        body_f: (B,) spatial_vector (fx, fy, fz, tx, ty, tz), world frame about the COM;
            each applying foot's wrench is ADDED (atomic).
        body_qd: (B,) spatial_vector twists (v_com, omega), world; body_mass: (B,) [kg].
            Required with ``cfg.approach_limit``: a sample point above the surface gets at
            most the pull that closes its gap in one step (see the twin's docstring); with
            ``cfg.approach_limit_in_contact`` False only while its foot touches nowhere.
        params: optional float32 (3,) device array [f0, g0, lam] replacing ``cfg.f0``,
            ``cfg.g0``, ``cfg.lam`` (so a ``wp.Tape`` gives their gradients).

    Under ``wp.Tape`` the wrench is differentiable w.r.t. body_q, body_com, face_points,
    face_weights, body_qd, body_mass and ``params``; the draw, thresholds, lag and patch
    membership have zero gradient by design (docs/differentiable.md). The state arrays
    are updated in place: gradients over several taped steps are exact only while the
    ``attached`` (and, in the ideal/binary modes, ``contact``/``flush``) flags stay the same.
    """
    W = foot_body.shape[0]
    dev = body_q.device
    limit = 0
    if cfg.approach_limit:
        limit = 1 if cfg.approach_limit_in_contact else 2
    if limit and (body_qd is None or body_mass is None):
        raise ValueError("cfg.approach_limit needs body_qd and body_mass")
    wp.launch(
        _adhesion_state_kernel,
        dim=(W, 4),
        inputs=[
            body_q,
            foot_body,
            face_points,
            wp.vec3(face_normal),
            magnet_cmd,
            contact_prob,
            int(use_geometric_contact),
            uniforms,
            prob_attach,
            float(cfg.contact_tol),
            float(cfg.liftoff_height),
            float(cfg.switch_time),
            int(cfg.epm_rule),
            float(cfg.hw_release_time),
            float(cfg.activation_threshold),
            float(cfg.recognition_threshold),
            float(dt),
        ],
        outputs=[
            state.epm_on,
            state.epm_cmd,
            state.switch_timer,
            state.draw_ok,
            state.armed,
            state.low_contact_timer,
            state.failed_event,
            state.failed_count,
            state.touchdown_event,
            state.attached,
            state.contact,
            state.flush,
            state.min_gap,
            state.tilt,
        ],
        device=dev,
    )
    wp.launch(
        _FACE_KERNEL[wp.float32],
        dim=(W, 4),
        inputs=[
            body_q,
            body_com,
            foot_body,
            face_points,
            face_weights,
            params,
            int(params is not None),
            float(cfg.f0),
            float(cfg.g0),
            float(cfg.lam),
            int(cfg.law),
            int(cfg.mode),
            int(cfg.alignment),
            1,
            state.attached,
            1,
            enabled,
            state.contact,
            state.flush,
            patches,
            patch_world,
            limit,
            float(cfg.approach_allowance),
            float(dt),
            body_qd if limit else None,
            body_mass if limit else None,
        ],
        outputs=[body_f, state.force_n],
        device=dev,
    )


@wp.kernel
def _adhesion_reset_kernel(
    mask: wp.array(dtype=wp.int32),
    placed: int,
    uniforms: wp.array2d(dtype=float),
    prob_attach: wp.array(dtype=float),
    epm_on: wp.array2d(dtype=wp.int32),
    epm_cmd: wp.array2d(dtype=wp.int32),
    switch_timer: wp.array2d(dtype=float),
    draw_ok: wp.array2d(dtype=wp.int32),
    armed: wp.array2d(dtype=wp.int32),
    low_contact_timer: wp.array2d(dtype=float),
    failed_event: wp.array2d(dtype=wp.int32),
    failed_count: wp.array2d(dtype=wp.int32),
    touchdown_event: wp.array2d(dtype=wp.int32),
):
    w, i = wp.tid()
    if mask[w] == 0:
        return
    epm_on[w, i] = 0
    epm_cmd[w, i] = 0
    switch_timer[w, i] = 0.0
    draw_ok[w, i] = 0
    armed[w, i] = 1
    low_contact_timer[w, i] = 0.0
    failed_event[w, i] = 0
    failed_count[w, i] = 0
    touchdown_event[w, i] = 0
    if placed != 0:
        # the robot is placed on the surface with its magnets on: each foot draws now
        ok = 0
        if uniforms[w, i] < prob_attach[w]:
            ok = 1
        draw_ok[w, i] = ok
        armed[w, i] = 0
        epm_on[w, i] = ok
        epm_cmd[w, i] = ok
        touchdown_event[w, i] = 1
        failed_event[w, i] = 1 - ok
        failed_count[w, i] = 1 - ok


def adhesion_reset(
    state: AdhesionState,
    mask: wp.array,
    uniforms: wp.array | None = None,
    prob_attach: wp.array | None = None,
) -> None:
    """Reset the feet of worlds with ``mask[w]`` != 0 (int32 (W,)), in place.

    Without ``uniforms``: EPM state and command off, timers 0, draw_ok 0, armed 1 (so
    every foot on the surface draws at the next step, as at a touchdown), failed_count 0,
    events 0. With ``uniforms`` (W, 4) and ``prob_attach`` (W,): the robot is *placed* on
    the surface with its magnets on, so each foot draws at once (``u < Prob_attach``); a
    foot whose draw succeeds starts attached with its EPM on (no 5 ms switching gap in
    which a robot on a wall or ceiling would drop), a failed draw counts as a failure.
    The reported outputs (attached, contact, force_n, ...) are refreshed by the next
    ``adhesion_step``.
    """
    placed = int(uniforms is not None)
    if placed and prob_attach is None:
        raise ValueError("adhesion_reset: uniforms need prob_attach")
    if not placed:
        uniforms = wp.zeros((1, 4), dtype=float, device=mask.device)
        prob_attach = wp.zeros(1, dtype=float, device=mask.device)
    wp.launch(
        _adhesion_reset_kernel,
        dim=(state.num_worlds, 4),
        inputs=[mask, placed, uniforms, prob_attach],
        outputs=[
            state.epm_on,
            state.epm_cmd,
            state.switch_timer,
            state.draw_ok,
            state.armed,
            state.low_contact_timer,
            state.failed_event,
            state.failed_count,
            state.touchdown_event,
        ],
        device=mask.device,
    )
