"""Per-episode domain-randomization draws on device.

Twin: ``magwarp.kernels.reference.randomization`` (uniform column layout documented there).
Run at resets; the env then writes the drawn gains/friction into the Newton model outside any
captured graph (DESIGN §5).
"""

from __future__ import annotations

import warp as wp

from .reference.randomization import (
    COL_ANKLE_KD,
    COL_ANKLE_KP,
    COL_DELAY,
    COL_FRICTION,
    COL_KD,
    COL_KP,
    COL_NOISE,
    COL_ORI_BIAS,
    DOMAIN_UNIFORMS,
    RandomizationRanges,
)

_COL_KP = wp.constant(COL_KP)
_COL_KD = wp.constant(COL_KD)
_COL_FRICTION = wp.constant(COL_FRICTION)
_COL_NOISE = wp.constant(COL_NOISE)
_COL_DELAY = wp.constant(COL_DELAY)
_COL_ANKLE_KP = wp.constant(COL_ANKLE_KP)
_COL_ANKLE_KD = wp.constant(COL_ANKLE_KD)
_COL_ORI_BIAS = wp.constant(COL_ORI_BIAS)


@wp.func
def _draw(u: float, lo: float, hi: float, enabled: int) -> float:
    if enabled == 0:
        return 0.5 * (lo + hi)
    return lo + u * (hi - lo)


@wp.kernel
def _sample_domain_kernel(
    uniforms: wp.array2d(dtype=wp.float32),
    mask: wp.array(dtype=wp.int32),
    enabled: int,
    kp_lo: float,
    kp_hi: float,
    kd_lo: float,
    kd_hi: float,
    mu_lo: float,
    mu_hi: float,
    ns_lo: float,
    ns_hi: float,
    delay_lo: float,
    delay_hi: float,
    akp_lo: float,
    akp_hi: float,
    akd_lo: float,
    akd_hi: float,
    bias_lo: float,
    bias_hi: float,
    physics_dt: float,
    kp: wp.array(dtype=wp.float32),
    kd: wp.array(dtype=wp.float32),
    friction: wp.array(dtype=wp.float32),
    noise_scale: wp.array(dtype=wp.float32),
    delay_steps: wp.array(dtype=wp.int32),
    ankle_kp: wp.array(dtype=wp.float32),
    ankle_kd: wp.array(dtype=wp.float32),
    ori_bias: wp.array(dtype=wp.vec3),
):
    w = wp.tid()
    if mask[w] == 0:
        return
    kp[w] = _draw(uniforms[w, _COL_KP], kp_lo, kp_hi, enabled)
    kd[w] = _draw(uniforms[w, _COL_KD], kd_lo, kd_hi, enabled)
    friction[w] = _draw(uniforms[w, _COL_FRICTION], mu_lo, mu_hi, enabled)
    noise_scale[w] = _draw(uniforms[w, _COL_NOISE], ns_lo, ns_hi, enabled)
    ankle_kp[w] = _draw(uniforms[w, _COL_ANKLE_KP], akp_lo, akp_hi, enabled)
    ankle_kd[w] = _draw(uniforms[w, _COL_ANKLE_KD], akd_lo, akd_hi, enabled)
    if enabled != 0:
        delay = delay_lo + uniforms[w, _COL_DELAY] * (delay_hi - delay_lo)
        delay_steps[w] = int(wp.floor(delay / physics_dt + 0.5))
        b = wp.vec3(0.0)
        for c in range(3):
            b[c] = bias_lo + uniforms[w, _COL_ORI_BIAS + c] * (bias_hi - bias_lo)
        ori_bias[w] = b
    else:
        delay_steps[w] = 0
        ori_bias[w] = wp.vec3(0.0)


def sample_domain(
    uniforms: wp.array,
    mask: wp.array,
    ranges: RandomizationRanges,
    physics_dt: float,
    kp: wp.array,
    kd: wp.array,
    friction: wp.array,
    noise_scale: wp.array,
    delay_steps: wp.array,
    ankle_kp: wp.array,
    ankle_kd: wp.array,
    ori_bias: wp.array,
) -> None:
    """Redraw the per-episode domain parameters of the masked worlds (others are untouched).

    Args:
        uniforms: (W, >= DOMAIN_UNIFORMS) float32 uniforms in [0, 1).
        mask: (W,) int32, nonzero = redraw this world.
        ranges: draw ranges; ``ranges.enabled=False`` writes the nominal values (midpoints,
            zero delay, zero bias). Fixed configuration (launch constants).
        physics_dt: physics step in s; the delay becomes floor(delay_s / dt + 0.5) steps.
        kp, kd: (W,) float32 joint PD gain scales in the paper's units (one per world, all
            joints; the env multiplies by S_p, S_d).
        friction: (W,) float32 foot friction coefficient.
        noise_scale: (W,) float32 observation-noise multiplier.
        delay_steps: (W,) int32 action delay in physics steps.
        ankle_kp: (W,) float32 ankle spring gain (N m/rad).
        ankle_kd: (W,) float32 ankle damping gain (N m s/rad).
        ori_bias: (W,) vec3 gravity-direction bias, rad per axis.
    """
    if uniforms.shape[1] < DOMAIN_UNIFORMS:
        raise ValueError(f"uniforms needs {DOMAIN_UNIFORMS} columns")
    r = ranges
    wp.launch(
        _sample_domain_kernel,
        dim=uniforms.shape[0],
        inputs=[
            uniforms,
            mask,
            int(r.enabled),
            *(float(v) for v in r.kp_scale),
            *(float(v) for v in r.kd_scale),
            *(float(v) for v in r.friction),
            *(float(v) for v in r.noise_scale),
            *(float(v) for v in r.action_delay_s),
            *(float(v) for v in r.ankle_kp),
            *(float(v) for v in r.ankle_kd),
            *(float(v) for v in r.ori_bias),
            float(physics_dt),
        ],
        outputs=[kp, kd, friction, noise_scale, delay_steps, ankle_kp, ankle_kd, ori_bias],
        device=uniforms.device,
    )
