"""NumPy twin of the EPM adhesion model (see docs/adhesion.md).

Gap laws, the multi-point face quadrature, the configuration dataclass and the per-step
attachment state machine exactly as the Warp kernel in ``magwarp.kernels.adhesion`` runs it.
Imports NumPy and the standard library only.

Conventions: the surface is the plane z = 0 of each world (normal +z), positions are
world-local, gaps are metres, forces newtons. A body pose ``body_q`` row is Warp's
transform layout ``(px, py, pz, qx, qy, qz, qw)``; wrenches are Newton's
``(fx, fy, fz, tx, ty, tz)`` in the world frame about the body's centre of mass.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# gap laws
LAW_RELUCTANCE = 0
LAW_EXPONENTIAL = 1
# force models
MODE_REALISTIC = 0
MODE_IDEAL = 1  # the paper's "w/o modeling" ablation
# alignment rule (realistic mode only)
ALIGN_CONTINUOUS = 0
ALIGN_BINARY = 1
# EPM command rule
RULE_SIM = 0
RULE_HARDWARE = 1

# Rounding guard [s] for timer comparisons (timers are float32 sums of dt).
TIMER_EPS = 1.0e-6

# Fields of the per-foot state, (name, dtype); every array has shape (W, 4).
STATE_FIELDS: tuple[tuple[str, type], ...] = (
    ("epm_on", np.int32),
    ("epm_cmd", np.int32),
    ("switch_timer", np.float32),
    ("draw_ok", np.int32),
    ("armed", np.int32),
    ("low_contact_timer", np.float32),
    ("failed_event", np.int32),
    ("failed_count", np.int32),
    ("touchdown_event", np.int32),
    ("attached", np.int32),
    ("contact", np.int32),
    ("flush", np.int32),
    ("force_n", np.float32),
    ("min_gap", np.float32),
    ("tilt", np.float32),
)


def gap_force(gap_m, f0: float = 697.0, g0: float = 0.36e-3):
    """Reluctance-law holding force F0 / (1 + g/g0)^2 [N] at air gap ``gap_m`` [m].

    The gap is clamped at 0 (a penetrating point gets F0). Elementwise; a scalar input
    gives a Python float, an array input an ndarray.
    """
    g = np.maximum(np.asarray(gap_m, dtype=np.float64), 0.0)
    out = f0 / (1.0 + g / g0) ** 2
    return float(out) if out.ndim == 0 else out


def gap_force_exponential(gap_m, f0: float = 697.0, lam: float = 0.376e-3):
    """Exponential holding-force law F0 exp(-g/lam) [N], gap clamped at 0. Elementwise."""
    g = np.maximum(np.asarray(gap_m, dtype=np.float64), 0.0)
    out = f0 * np.exp(-g / lam)
    return float(out) if out.ndim == 0 else out


def gap_force_law(gap_m, law: int, f0: float, g0: float, lam: float):
    """Dispatch on ``law`` (LAW_RELUCTANCE or LAW_EXPONENTIAL)."""
    if law == LAW_EXPONENTIAL:
        return gap_force_exponential(gap_m, f0, lam)
    return gap_force(gap_m, f0, g0)


def face_sample_points(radius_m: float, k: int = 9) -> tuple[np.ndarray, np.ndarray]:
    """Quadrature points and weights of a flat disc EPM face of radius ``radius_m`` [m].

    The points lie in the FACE frame: the face is the plane z = 0 of that frame, its
    outward normal (towards the steel) is (0, 0, -1), the disc is centred on the origin.
    The caller maps them into the foot body frame.

    Rules (weights sum to 1; exact disc moments noted):
      k = 1        the centre.
      k odd >= 3   centre with weight 1/4 plus k-1 points on a ring of radius
                   sqrt(2/3) R, weight 3/(4(k-1)) each (k = 9: exact for polynomials up
                   to degree 5 on the disc).
      k even >= 2  k points on a ring of radius R/sqrt(2), weight 1/k each (exact up to
                   degree 3).
    The first ring point lies on the face's +x axis. Returns ``(points (k, 3), weights (k,))``.
    """
    if k < 1:
        raise ValueError(f"k must be >= 1, got {k}")
    r = float(radius_m)
    if k == 1:
        return np.zeros((1, 3)), np.ones(1)
    if k % 2 == 1:
        n, ring_r, w_c = k - 1, r * np.sqrt(2.0 / 3.0), 0.25
    else:
        n, ring_r, w_c = k, r / np.sqrt(2.0), 0.0
    a = 2.0 * np.pi * np.arange(n) / n
    ring = np.stack([ring_r * np.cos(a), ring_r * np.sin(a), np.zeros(n)], axis=1)
    w_ring = np.full(n, (1.0 - w_c) / n)
    if w_c > 0.0:
        return np.vstack([np.zeros((1, 3)), ring]), np.concatenate([[w_c], w_ring])
    return ring, w_ring


@dataclass(frozen=True)
class AdhesionConfig:
    """Fixed adhesion-model configuration (units SI). See docs/adhesion.md for choices."""

    law: int = LAW_RELUCTANCE
    f0: float = 697.0  # holding force at zero gap [N]
    g0: float = 0.36e-3  # reluctance-law gap scale [m]
    lam: float = 0.376e-3  # exponential-law decay length [m]
    contact_tol: float = 0.5e-3  # a point within this gap [m] is "touching"
    liftoff_height: float = 3.0e-3  # min gap [m] above which a foot re-arms its draw
    switch_time: float = 5.0e-3  # EPM switching lag [s]
    mode: int = MODE_REALISTIC
    alignment: int = ALIGN_CONTINUOUS
    epm_rule: int = RULE_SIM
    hw_release_time: float = 0.02  # hardware rule: off after c~ < thr for longer [s]
    activation_threshold: float = 0.5  # a_magnet >= this: magnet requested
    recognition_threshold: float = 0.5  # c~ >= this: contact recognised
    approach_limit: bool = False  # cap the pull on points not yet touching (docs/adhesion.md)
    approach_allowance: float = 2e-3  # [m] penetration the capped pull may cause
    # False: the cap applies only while no point of the foot touches (an approaching foot);
    # a foot in contact then gets the full law on its raised points (docs/adhesion.md)
    approach_limit_in_contact: bool = True


def new_adhesion_state_ref(num_worlds: int) -> dict[str, np.ndarray]:
    """Fresh per-foot state, shape (W, 4) per field: all zero except ``armed`` = 1."""
    st = {name: np.zeros((num_worlds, 4), dtype=dt) for name, dt in STATE_FIELDS}
    st["armed"][:] = 1
    return st


def adhesion_reset_ref(
    state: dict[str, np.ndarray], mask, uniforms=None, prob_attach=None
) -> dict[str, np.ndarray]:
    """Twin of ``adhesion_reset``: reset the feet of worlds with ``mask`` != 0 (returns a copy).

    EPM state and command off, timers 0, draw_ok 0, armed 1 (every foot on the surface
    draws at the next step), failed_count 0, events 0. With ``uniforms`` (W, 4) and
    ``prob_attach`` (W,) the robot is placed with its magnets on: every foot draws now and
    starts attached (EPM on) when the draw succeeds. Outputs are left as they are.
    """
    st = {k: v.copy() for k, v in state.items()}
    m = np.asarray(mask) != 0
    for name in (
        "epm_on",
        "epm_cmd",
        "switch_timer",
        "draw_ok",
        "low_contact_timer",
        "failed_event",
        "failed_count",
        "touchdown_event",
    ):
        st[name][m] = 0
    st["armed"][m] = 1
    if uniforms is not None:
        ok = (np.asarray(uniforms, np.float32) < np.asarray(prob_attach, np.float32)[:, None])
        ok = ok.astype(np.int32)
        for name in ("draw_ok", "epm_on", "epm_cmd"):
            st[name][m] = ok[m]
        st["armed"][m] = 0
        st["touchdown_event"][m] = 1
        st["failed_event"][m] = 1 - ok[m]
        st["failed_count"][m] = 1 - ok[m]
    return st


def quat_rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate vectors ``v`` (..., 3) by unit quaternions ``q`` (..., 4) in (x, y, z, w) order."""
    u = q[..., :3]
    w = q[..., 3:4]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def transform_points(body_q: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Apply transforms ``body_q`` (..., 7) to points ``p`` (..., 3)."""
    return body_q[..., :3] + quat_rotate(body_q[..., 3:7], p)


def _points_in_patches(xy: np.ndarray, world: np.ndarray, patches, patch_world) -> np.ndarray:
    """Boolean mask: point (x, y) of world ``world`` lies in a patch (closed rectangle)."""
    inside = np.zeros(xy.shape[:-1], dtype=bool)
    rects = np.asarray(patches).reshape(-1, 4)
    for rect, pw in zip(rects, np.asarray(patch_world).reshape(-1), strict=True):
        x0, y0, x1, y1 = rect
        hit = (xy[..., 0] >= x0) & (xy[..., 0] <= x1) & (xy[..., 1] >= y0) & (xy[..., 1] <= y1)
        if pw >= 0:
            hit &= world == pw
        inside |= hit
    return inside


def adhesion_step_ref(
    state: dict[str, np.ndarray],
    cfg: AdhesionConfig,
    body_q: np.ndarray,
    body_com: np.ndarray,
    foot_body: np.ndarray,
    face_points: np.ndarray,
    face_weights: np.ndarray,
    face_normal: np.ndarray,
    magnet_cmd: np.ndarray,
    contact_prob: np.ndarray,
    use_geometric_contact: int,
    uniforms: np.ndarray,
    prob_attach: np.ndarray,
    enabled: np.ndarray,
    patches: np.ndarray,
    patch_world: np.ndarray,
    dt: float,
    body_f: np.ndarray | None = None,
    body_qd: np.ndarray | None = None,
    body_mass: np.ndarray | None = None,
) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """One physics step of the adhesion model for W worlds x 4 feet (twin of ``adhesion_step``).

    Args:
        state: per-foot state dict (fields of ``STATE_FIELDS``, shape (W, 4)); not modified.
        body_q: (B, 7) body poses (px, py, pz, qx, qy, qz, qw), world-local.
        body_com: (B, 3) centres of mass in the body frame [m].
        foot_body: (W, 4) body index of each foot.
        face_points: (K, 3) face sample points in the foot body frame [m].
        face_weights: (K,) quadrature weights (sum 1).
        face_normal: (3,) outward face normal in the foot body frame.
        magnet_cmd: (W, 4) a_magnet; contact_prob: (W, 4) c~ (ignored when
            ``use_geometric_contact`` is 1: this step's geometric contact flag is used).
        uniforms: (W, 4) draws in [0, 1), consumed at touchdowns.
        prob_attach: (W,) Prob_attach; enabled: (W,) 0 = no force applied.
        patches: (P, 4) non-ferromagnetic rectangles (x0, y0, x1, y1); patch_world: (P,)
            world index or -1 for all.
        dt: step [s].
        body_f: (B, 6) wrenches to add to (a copy is returned); zeros if None.
        body_qd: (B, 6) body twists (v_com_world, omega_world) and body_mass: (B,) [kg],
            used only with ``cfg.approach_limit``: a point above the surface (g > 0) gets at
            most ``w m ((g + allowance) / dt - s) / dt`` (s = its closing speed): the pull
            that closes its gap in one step with at most ``cfg.approach_allowance`` of
            overshoot, so a discrete step never drives the foot through the surface. With
            ``cfg.approach_limit_in_contact`` False only feet with no point touching
            (``contact`` 0) are capped.

    Returns:
        ``(new_state, body_f)``: the updated state dict (same fields, outputs included,
        plus ``"wrench"`` (W, 4, 6), each foot's added wrench) and the new (B, 6) wrenches.
    """
    f32 = np.float32
    st = {k: np.array(v, copy=True) for k, v in state.items() if k != "wrench"}
    W = foot_body.shape[0]
    body_q = np.asarray(body_q, dtype=np.float64)
    fb = np.asarray(foot_body)
    bq = body_q[fb]  # (W, 4, 7)
    pts = transform_points(bq[:, :, None, :], np.asarray(face_points, np.float64)[None, None])
    z = pts[..., 2]  # (W, 4, K)
    gaps = np.maximum(z, 0.0)
    min_z = z.min(axis=-1)
    max_z = z.max(axis=-1)
    n_w = quat_rotate(bq[..., 3:7], np.broadcast_to(np.asarray(face_normal, np.float64), (W, 4, 3)))
    tilt = np.arctan2(np.hypot(n_w[..., 0], n_w[..., 1]), -n_w[..., 2])

    tol = f32(cfg.contact_tol)
    contact = (min_z.astype(f32) <= tol).astype(np.int32)
    flush = (max_z.astype(f32) <= tol).astype(np.int32)

    # (b) touchdown draw
    touchdown = (st["armed"] == 1) & (contact == 1)
    ok = (np.asarray(uniforms, f32) < np.asarray(prob_attach, f32)[:, None]).astype(np.int32)
    st["draw_ok"] = np.where(touchdown, ok, st["draw_ok"]).astype(np.int32)
    st["armed"] = np.where(touchdown, 0, st["armed"]).astype(np.int32)
    failed = (touchdown & (ok == 0)).astype(np.int32)
    st["failed_event"] = failed
    st["failed_count"] = (st["failed_count"] + failed).astype(np.int32)
    st["touchdown_event"] = touchdown.astype(np.int32)
    # (c) lift-off re-arms
    st["armed"] = np.where(min_z.astype(f32) > f32(cfg.liftoff_height), 1, st["armed"]).astype(
        np.int32
    )

    # (d) EPM command
    c_tilde = contact.astype(f32) if use_geometric_contact else np.asarray(contact_prob, f32)
    recog = c_tilde >= f32(cfg.recognition_threshold)
    act = np.asarray(magnet_cmd, f32) >= f32(cfg.activation_threshold)
    cond = recog & act & (st["draw_ok"] == 1)
    lct = np.where(recog, f32(0.0), (st["low_contact_timer"] + f32(dt)).astype(f32)).astype(f32)
    st["low_contact_timer"] = lct
    if cfg.epm_rule == RULE_HARDWARE:
        release = (~act) | (lct > f32(cfg.hw_release_time) + f32(TIMER_EPS))
        cmd = np.where(cond, 1, np.where(release, 0, st["epm_cmd"]))
    else:
        cmd = cond.astype(np.int32)
    st["epm_cmd"] = cmd.astype(np.int32)

    # (e) switching lag
    pending = st["epm_cmd"] != st["epm_on"]
    due = pending & (st["switch_timer"] >= f32(cfg.switch_time) - f32(TIMER_EPS))
    st["epm_on"] = np.where(due, st["epm_cmd"], st["epm_on"]).astype(np.int32)
    st["switch_timer"] = np.where(
        pending & ~due, (st["switch_timer"] + f32(dt)).astype(f32), f32(0.0)
    ).astype(f32)

    # (f) force
    attached = (st["epm_on"] == 1) & (st["draw_ok"] == 1)
    st["attached"] = attached.astype(np.int32)
    apply = attached & (np.asarray(enabled)[:, None] != 0)
    w = np.asarray(face_weights, np.float64)[None, None, :]
    if cfg.mode == MODE_IDEAL:
        per_pt = np.where(contact[..., None] == 1, cfg.f0 * w, 0.0)
    elif cfg.alignment == ALIGN_BINARY:
        per_pt = np.where(flush[..., None] == 1, cfg.f0 * w, 0.0)
    else:
        per_pt = w * gap_force_law(gaps, cfg.law, cfg.f0, cfg.g0, cfg.lam)
    com_w = transform_points(bq, np.asarray(body_com, np.float64)[fb])  # (W, 4, 3)
    if cfg.approach_limit:
        qd = np.asarray(body_qd, np.float64)[fb]  # (W, 4, 6)
        v_pt = qd[:, :, None, :3] + np.cross(qd[:, :, None, 3:], pts - com_w[:, :, None, :])
        closing = -v_pt[..., 2]
        m_pt = w * np.asarray(body_mass, np.float64)[fb][..., None]
        cap = np.maximum(m_pt * ((z + cfg.approach_allowance) / dt - closing) / dt, 0.0)
        capped = z > 0.0
        if not cfg.approach_limit_in_contact:
            capped = capped & (contact[..., None] == 0)
        per_pt = np.where(capped, np.minimum(per_pt, cap), per_pt)
    worlds = np.broadcast_to(np.arange(W)[:, None, None], z.shape)
    per_pt = np.where(_points_in_patches(pts[..., :2], worlds, patches, patch_world), 0.0, per_pt)
    per_pt = np.where(apply[..., None], per_pt, 0.0)

    fvec = np.zeros((*per_pt.shape, 3))
    fvec[..., 2] = -per_pt
    torque = np.cross(pts - com_w[:, :, None, :], fvec).sum(axis=2)
    force = fvec.sum(axis=2)
    wrench = np.concatenate([force, torque], axis=-1)  # (W, 4, 6)

    out_f = np.zeros((body_q.shape[0], 6)) if body_f is None else np.array(body_f, np.float64)
    np.add.at(out_f, fb.reshape(-1), wrench.reshape(-1, 6))

    st["contact"] = contact
    st["flush"] = flush
    st["force_n"] = per_pt.sum(axis=-1).astype(f32)
    st["min_gap"] = min_z.astype(f32)
    st["tilt"] = tilt.astype(f32)
    st["wrench"] = wrench
    return st, out_f
