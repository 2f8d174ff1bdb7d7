"""Curriculum schedule values and per-world gravity in Warp.

The iteration counter lives in a device array so that a captured CUDA graph sees it
change; the schedule breakpoints are fixed launch constants. NumPy twin:
``magwarp.kernels.reference.curriculum``; description: docs/curriculum.md.
"""

from __future__ import annotations

import math

import warp as wp

from .reference.curriculum import CurriculumSchedule

__all__ = ["broadcast_scalar", "curriculum_values", "draw_prob_attach", "gravity_from_theta"]


@wp.kernel
def _curriculum_kernel(
    iteration: wp.array(dtype=wp.int32),
    flat_end: int,
    theta_ramp: int,
    p_start: int,
    p_ramp: int,
    p_final: float,
    kappa_log_base: float,
    kappa_start: int,
    smooth_start: int,
    theta_max: float,
    curriculum: int,
    probabilistic: int,
    flat_adhesion: int,
    theta_out: wp.array(dtype=float),
    p_out: wp.array(dtype=float),
    kappa_out: wp.array(dtype=float),
    adhesion_on_out: wp.array(dtype=wp.int32),
    smooth_on_out: wp.array(dtype=wp.int32),
):
    t = iteration[0]
    theta = theta_max
    adhesion_on = 1
    smooth_on = 1
    if curriculum != 0:
        ramp = float(wp.max(theta_ramp, 1))
        theta = wp.min(theta_max, wp.max(0.0, theta_max * float(t - flat_end) / ramp))
        if t <= flat_end and flat_adhesion == 0:
            adhesion_on = 0
        if t < smooth_start:
            smooth_on = 0
    p = 1.0
    if probabilistic != 0:
        pr = wp.max(p_ramp, 1)
        n = wp.min(wp.max(t - p_start, 0), pr)
        p = 1.0 - (1.0 - p_final) * float(n) / float(pr)
    theta_out[0] = theta
    p_out[0] = p
    kappa_out[0] = wp.exp(float(wp.max(t - kappa_start, 0)) * kappa_log_base)
    adhesion_on_out[0] = adhesion_on
    smooth_on_out[0] = smooth_on


def curriculum_values(
    iteration: wp.array,
    s: CurriculumSchedule,
    theta_out: wp.array,
    p_out: wp.array,
    kappa_out: wp.array,
    adhesion_on_out: wp.array,
    smooth_on_out: wp.array,
) -> None:
    """Evaluate the schedule at ``iteration[0]`` (int32 (1,)) into one-element outputs.

    Writes theta [rad] (float32), Prob_attach (float32), kappa (float32), and int32 flags
    adhesion-on and smoothness-on. One thread; no host synchronisation.
    """
    wp.launch(
        _curriculum_kernel,
        dim=1,
        inputs=[
            iteration,
            int(s.flat_end),
            int(s.theta_ramp),
            int(s.p_start),
            int(s.p_ramp),
            float(s.p_final),
            # log computed in double on the host: float32 pow(0.99975, n) drifts ~1e-3
            float(math.log(s.kappa_base)),
            int(s.kappa_start),
            int(s.smooth_start),
            float(s.theta_max),
            int(bool(s.curriculum)),
            int(bool(s.probabilistic)),
            int(bool(s.flat_adhesion)),
        ],
        outputs=[theta_out, p_out, kappa_out, adhesion_on_out, smooth_on_out],
        device=iteration.device,
    )


@wp.kernel
def _gravity_kernel(theta: wp.array(dtype=float), g: float, gravity_out: wp.array(dtype=wp.vec3)):
    i = wp.tid()
    th = theta[i]
    gravity_out[i] = wp.vec3(-g * wp.sin(th), 0.0, -g * wp.cos(th))


def gravity_from_theta(theta: wp.array, gravity_out: wp.array, g: float = 9.81) -> None:
    """Per-world gravity R_y(theta) (0, 0, -g) [m/s^2] into ``gravity_out[0:W]``.

    ``theta``: float32 (W,) [rad]. ``gravity_out``: vec3 array with at least W entries;
    Newton's ``model.gravity`` (W local worlds, then the global entry) can be passed
    directly: the global entry is left untouched. Call the solver's
    ``notify_model_changed(MODEL_PROPERTIES)`` afterwards where the solver needs it.
    """
    wp.launch(
        _gravity_kernel,
        dim=theta.shape[0],
        inputs=[theta, float(g)],
        outputs=[gravity_out],
        device=theta.device,
    )


@wp.kernel
def _broadcast_float_kernel(src: wp.array(dtype=float), dst: wp.array(dtype=float)):
    i = wp.tid()
    dst[i] = src[0]


@wp.kernel
def _broadcast_int_kernel(src: wp.array(dtype=wp.int32), dst: wp.array(dtype=wp.int32)):
    i = wp.tid()
    dst[i] = src[0]


def broadcast_scalar(src: wp.array, dst: wp.array) -> None:
    """Copy ``src[0]`` into every element of ``dst`` (both float32 or both int32, 1-D)."""
    kernel = _broadcast_int_kernel if src.dtype == wp.int32 else _broadcast_float_kernel
    wp.launch(kernel, dim=dst.shape[0], inputs=[src], outputs=[dst], device=dst.device)


@wp.kernel
def _draw_prob_attach_kernel(
    mask: wp.array(dtype=wp.int32),
    uniforms: wp.array(dtype=float),
    bounds: wp.array(dtype=float),
    prob_attach: wp.array(dtype=float),
):
    w = wp.tid()
    if mask[w] != 0:
        low = bounds[0]
        prob_attach[w] = low + (bounds[1] - low) * uniforms[w]


def draw_prob_attach(
    mask: wp.array, uniforms: wp.array, bounds: wp.array, prob_attach: wp.array
) -> None:
    """Draw each flagged world's Prob_attach uniformly between ``bounds[0]`` and ``bounds[1]``.

    ``mask``: int32 (W,), nonzero = draw (a reset); ``uniforms``: float32 (W,) in [0, 1);
    ``bounds``: float32 (2,) on the device, so that a captured graph sees them change;
    ``prob_attach``: float32 (W,), written where flagged and left alone elsewhere. Equal
    bounds pin every drawn world to that value. NumPy twin:
    :func:`magwarp.kernels.reference.curriculum.draw_prob_attach_ref`.
    """
    wp.launch(
        _draw_prob_attach_kernel,
        dim=prob_attach.shape[0],
        inputs=[mask, uniforms, bounds],
        outputs=[prob_attach],
        device=prob_attach.device,
    )
