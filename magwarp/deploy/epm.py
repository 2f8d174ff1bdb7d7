"""EPM switching rules of the deploy runtime, evaluated once per control step (NumPy).

Per foot, ``c~`` is the estimator's contact probability and ``a`` the policy's magnet
command (``magnet_threshold`` / ``contact_threshold`` 0.5, paper Eq. 2-3):

- ``sim``: the env's rule, ON exactly while ``c~ >= 0.5 and a >= 0.5``.
- ``hardware``: the paper's hardware rule: switched ON when both hold; once ON it stays ON
  unless ``a < 0.5`` or ``c~`` has stayed below 0.5 for more than ``release_time``
  (0.02 s), counted in control steps of ``dt``.

Both are the env's ``adhesion.epm_rule`` (``magwarp.kernels.reference.adhesion``) without
the simulator's touchdown draw: on a robot the magnet is simply commanded. The env counts
the low-contact time per physics step; with c~ constant over a control step the release
falls in the same control step (the second one below 0.5 for 20 ms at 50 Hz).
"""

from __future__ import annotations

import numpy as np

from magwarp.errors import ConfigError

RULES: tuple[str, ...] = ("sim", "hardware")
TIMER_EPS = 1.0e-6
"""Rounding guard [s] for the float32 low-contact timer (as in the env)."""


class EpmRule:
    """Commanded EPM state of ``num_robots`` x 4 feet and the switching pulses.

    Args:
        num_robots: batch size B.
        rule: ``sim`` or ``hardware``.
        dt: control period [s] (the timer's increment).
        release_time: hardware rule: ON holds until c~ < threshold for longer than this [s].
        magnet_threshold, contact_threshold: a >= magnet_threshold requests the magnet,
            c~ >= contact_threshold recognises contact.
    """

    def __init__(
        self,
        num_robots: int,
        rule: str = "sim",
        dt: float = 0.02,
        release_time: float = 0.02,
        magnet_threshold: float = 0.5,
        contact_threshold: float = 0.5,
    ):
        if rule not in RULES:
            raise ConfigError(f"EPM rule must be one of {', '.join(RULES)}, got {rule!r}")
        self.rule = rule
        self.dt = np.float32(dt)
        self.release_time = np.float32(release_time)
        self.magnet_threshold = np.float32(magnet_threshold)
        self.contact_threshold = np.float32(contact_threshold)
        self.on = np.zeros((num_robots, 4), dtype=bool)
        self.low_contact_time = np.zeros((num_robots, 4), dtype=np.float32)

    def reset(self, mask: np.ndarray | None = None, on: bool = True) -> None:
        """Start the masked robots (all if None) with every magnet ``on`` (placed attached,
        as the env places a reset robot) and a zero low-contact timer. No pulse."""
        m = slice(None) if mask is None else np.asarray(mask, dtype=bool)
        self.on[m] = on
        self.low_contact_time[m] = 0.0

    def step(
        self, magnet_cmd: np.ndarray, contact_prob: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Update with this step's (B, 4) commands and contact probabilities.

        Returns ``(on, pulse)``: the commanded state (B, 4) bool after the step and the
        pulses to send (B, 4) int8: +1 switch ON, -1 switch OFF, 0 nothing.
        """
        f32 = np.float32
        recog = np.asarray(contact_prob, f32) >= self.contact_threshold
        act = np.asarray(magnet_cmd, f32) >= self.magnet_threshold
        cond = recog & act
        self.low_contact_time = np.where(recog, f32(0.0), self.low_contact_time + self.dt).astype(
            f32
        )
        if self.rule == "hardware":
            release = ~act | (self.low_contact_time > self.release_time + f32(TIMER_EPS))
            new = np.where(cond, True, np.where(release, False, self.on))
        else:
            new = cond
        pulse = new.astype(np.int8) - self.on.astype(np.int8)
        self.on = new
        return new.copy(), pulse
