"""EPM adhesion model in Warp: air-gap law, multi-point face, attachment state machine.

The NumPy twin with identical semantics is ``magwarp.kernels.reference.adhesion``; the
model and every chosen number are described in docs/adhesion.md.

Per physics step and foot (one thread per (world, foot)):
(a) face sample points -> per-point gaps, min gap, tilt, flush and contact flags;
(b) touchdown (armed and in contact) -> draw ``u < Prob_attach``;
(c) min gap above the lift-off height re-arms the draw;
(d) EPM command (sim or hardware rule); (e) switching lag;
(f) the attached foot's magnetic wrench is added to ``body_f``.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from .reference.adhesion import (
    ALIGN_BINARY,
    LAW_EXPONENTIAL,
    LAW_RELUCTANCE,
    MODE_IDEAL,
    RULE_HARDWARE,
    STATE_FIELDS,
    TIMER_EPS,
    AdhesionConfig,
)

__all__ = [
    "AdhesionState",
    "adhesion_reset",
    "adhesion_step",
    "gap_force_params_wp",
    "gap_force_wp",
]


@wp.func
def _gap_force_reluctance(gap: float, f0: float, g0: float) -> float:
    s = 1.0 + wp.max(gap, 0.0) / g0
    return f0 / (s * s)


@wp.func
def _gap_force_exponential(gap: float, f0: float, lam: float) -> float:
    return f0 * wp.exp(-wp.max(gap, 0.0) / lam)


@wp.func
def _gap_force(gap: float, f0: float, g0: float, lam: float, law: int) -> float:
    if law == LAW_EXPONENTIAL:
        return _gap_force_exponential(gap, f0, lam)
    return _gap_force_reluctance(gap, f0, g0)


@wp.kernel
def _gap_force_kernel(
    gaps: wp.array(dtype=float),
    f0: float,
    g0: float,
    lam: float,
    law: int,
    out: wp.array(dtype=float),
):
    i = wp.tid()
    out[i] = _gap_force(gaps[i], f0, g0, lam, law)


@wp.kernel
def _gap_force_params_kernel(
    gaps: wp.array(dtype=float),
    params: wp.array(dtype=float),
    law: int,
    out: wp.array(dtype=float),
):
    i = wp.tid()
    out[i] = _gap_force(gaps[i], params[0], params[1], params[2], law)


def gap_force_wp(
    gaps: wp.array,
    out: wp.array,
    f0: float = 697.0,
    g0: float = 0.36e-3,
    law: int = LAW_RELUCTANCE,
    lam: float = 0.376e-3,
) -> None:
    """Elementwise holding force ``out[i] = F(gaps[i])`` [N] for gaps [m] (float32 arrays).

    ``law`` is LAW_RELUCTANCE (F0/(1+g/g0)^2) or LAW_EXPONENTIAL (F0 exp(-g/lam)); the gap
    is clamped at 0. Differentiable w.r.t. ``gaps`` under ``wp.Tape``.
    """
    wp.launch(
        _gap_force_kernel,
        dim=gaps.shape[0],
        inputs=[gaps, float(f0), float(g0), float(lam), int(law)],
        outputs=[out],
        device=gaps.device,
    )


def gap_force_params_wp(
    gaps: wp.array, params: wp.array, out: wp.array, law: int = LAW_RELUCTANCE
) -> None:
    """Like :func:`gap_force_wp` with ``params = [f0 N, g0 m, lam m]`` in a float32 array (3,).

    Differentiable w.r.t. both ``gaps`` and ``params`` (e.g. to fit a measured curve).
    """
    wp.launch(
        _gap_force_params_kernel,
        dim=gaps.shape[0],
        inputs=[gaps, params, int(law)],
        outputs=[out],
        device=gaps.device,
    )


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

    def __init__(self, num_worlds: int, device=None):
        self.num_worlds = int(num_worlds)
        self.device = wp.get_device(device)
        for name, dt in STATE_FIELDS:
            arr = wp.zeros((self.num_worlds, 4), dtype=_WP_DTYPES[dt], device=self.device)
            setattr(self, name, arr)
        self.armed.fill_(1)

    def numpy(self) -> dict[str, np.ndarray]:
        """Copy every field to the host (not for per-step use)."""
        return {name: getattr(self, name).numpy() for name in self.FIELDS}

    def assign(self, values: dict[str, np.ndarray]) -> None:
        """Overwrite the fields present in ``values`` (host arrays of shape (W, 4))."""
        for name, dt in STATE_FIELDS:
            if name in values:
                getattr(self, name).assign(np.asarray(values[name], dtype=dt))


@wp.kernel
def _adhesion_step_kernel(
    body_q: wp.array(dtype=wp.transform),
    body_com: wp.array(dtype=wp.vec3),
    foot_body: wp.array2d(dtype=wp.int32),
    face_points: wp.array(dtype=wp.vec3),
    face_weights: wp.array(dtype=float),
    face_normal: wp.vec3,
    magnet_cmd: wp.array2d(dtype=float),
    contact_prob: wp.array2d(dtype=float),
    use_geometric_contact: int,
    uniforms: wp.array2d(dtype=float),
    prob_attach: wp.array(dtype=float),
    enabled: wp.array(dtype=wp.int32),
    patches: wp.array(dtype=wp.vec4),
    patch_world: wp.array(dtype=wp.int32),
    law: int,
    f0: float,
    g0: float,
    lam: float,
    contact_tol: float,
    liftoff_height: float,
    switch_time: float,
    mode: int,
    alignment: int,
    epm_rule: int,
    hw_release_time: float,
    activation_threshold: float,
    recognition_threshold: float,
    dt: float,
    approach_limit: int,
    approach_allowance: float,
    body_qd: wp.array(dtype=wp.spatial_vector),
    body_mass: wp.array(dtype=float),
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
    force_out: wp.array2d(dtype=float),
    min_gap_out: wp.array2d(dtype=float),
    tilt_out: wp.array2d(dtype=float),
    body_f: wp.array(dtype=wp.spatial_vector),
):
    w, i = wp.tid()
    b = foot_body[w, i]
    X = body_q[b]
    num_k = face_points.shape[0]

    # (a) geometry
    # dynamic loop variables need explicit constructors in Warp
    min_z = float(1.0e30)  # noqa: UP018
    max_z = float(-1.0e30)  # noqa: UP018
    for k in range(num_k):
        z = wp.transform_point(X, face_points[k])[2]
        min_z = wp.min(min_z, z)
        max_z = wp.max(max_z, z)
    n_w = wp.quat_rotate(wp.transform_get_rotation(X), face_normal)
    # atan2 keeps small tilts accurate in float32 (acos near 1 loses ~3e-4 rad)
    tilt = wp.atan2(wp.sqrt(n_w[0] * n_w[0] + n_w[1] * n_w[1]), -n_w[2])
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

    # (f) force
    attached = 0
    if on == 1 and ok == 1:
        attached = 1
    apply = attached == 1 and enabled[w] != 0
    com_w = wp.transform_point(X, body_com[b])
    f_tot = wp.vec3(0.0)
    t_tot = wp.vec3(0.0)
    f_n = float(0.0)  # noqa: UP018
    if apply:
        num_p = patches.shape[0]
        v_com = wp.vec3(0.0)
        omega = wp.vec3(0.0)
        m_foot = float(0.0)  # noqa: UP018
        if approach_limit != 0:
            v_com = wp.spatial_top(body_qd[b])
            omega = wp.spatial_bottom(body_qd[b])
            m_foot = body_mass[b]
        for k in range(num_k):
            p = wp.transform_point(X, face_points[k])
            mag = float(0.0)  # noqa: UP018
            if mode == MODE_IDEAL:
                if contact == 1:
                    mag = f0 * face_weights[k]
            elif alignment == ALIGN_BINARY:
                if flush == 1:
                    mag = f0 * face_weights[k]
            else:
                mag = face_weights[k] * _gap_force(p[2], f0, g0, lam, law)
            if approach_limit != 0 and p[2] > 0.0:
                # speculative bound: no more pull than closes this point's gap in one step
                closing = -(v_com + wp.cross(omega, p - com_w))[2]
                cap = face_weights[k] * m_foot * ((p[2] + approach_allowance) / dt - closing) / dt
                mag = wp.min(mag, wp.max(cap, 0.0))
            for j in range(num_p):
                r = patches[j]
                pw = patch_world[j]
                in_x = p[0] >= r[0] and p[0] <= r[2]
                if (pw < 0 or pw == w) and in_x and p[1] >= r[1] and p[1] <= r[3]:
                    mag = 0.0
            f = wp.vec3(0.0, 0.0, -mag)
            f_tot = f_tot + f
            t_tot = t_tot + wp.cross(p - com_w, f)
            f_n = f_n + mag
        wp.atomic_add(body_f, b, wp.spatial_vector(f_tot, t_tot))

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
    force_out[w, i] = f_n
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
            most the pull that closes its gap in one step (see the twin's docstring).
    """
    W = foot_body.shape[0]
    limit = int(bool(cfg.approach_limit))
    if limit and (body_qd is None or body_mass is None):
        raise ValueError("cfg.approach_limit needs body_qd and body_mass")
    if body_qd is None:
        body_qd = wp.zeros(1, dtype=wp.spatial_vector, device=body_q.device)
    if body_mass is None:
        body_mass = wp.zeros(1, dtype=float, device=body_q.device)
    wp.launch(
        _adhesion_step_kernel,
        dim=(W, 4),
        inputs=[
            body_q,
            body_com,
            foot_body,
            face_points,
            face_weights,
            wp.vec3(face_normal),
            magnet_cmd,
            contact_prob,
            int(use_geometric_contact),
            uniforms,
            prob_attach,
            enabled,
            patches,
            patch_world,
            int(cfg.law),
            float(cfg.f0),
            float(cfg.g0),
            float(cfg.lam),
            float(cfg.contact_tol),
            float(cfg.liftoff_height),
            float(cfg.switch_time),
            int(cfg.mode),
            int(cfg.alignment),
            int(cfg.epm_rule),
            float(cfg.hw_release_time),
            float(cfg.activation_threshold),
            float(cfg.recognition_threshold),
            float(dt),
            limit,
            float(cfg.approach_allowance),
            body_qd,
            body_mass,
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
            state.force_n,
            state.min_gap,
            state.tilt,
            body_f,
        ],
        device=body_q.device,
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
