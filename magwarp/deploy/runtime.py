"""The on-robot control loop around an exported ONNX policy (onnxruntime + NumPy only).

Per control step (50 Hz for the default export) :meth:`ClimbRuntime.step` takes the raw
measured signals and returns the joint targets and EPM pulses, reproducing what the env
feeds the policy (``magwarp.env.ClimbEnv._observe``, docs/observations.md):

1. on the first step after :meth:`ClimbRuntime.reset` the q / qd histories are filled
   with the current measurement, the low-pass filter starts from the raw value, the gait
   clock is 0 and the previous joint targets are the nominal pose;
2. the observation is assembled by the NumPy twin
   ``magwarp.kernels.reference.observations.raw_observation`` (clock from the runtime's own
   episode time, optional simulated sensor noise), then filtered
   (``obs_f = (1 - alpha) obs_f_old + alpha obs``, alpha from the model, 0.35) and kept in
   float32 as the env keeps it; the histories then take the current q, qd;
3. the ONNX graph maps it to ``actions`` (12 joint actions, 4 magnet commands) and the
   estimator outputs; joint targets = nominal + action_scale * clip(a, +-action_clip),
   except in an episode's first ``settle_steps`` control steps, where they are the
   nominal pose (the env's ``sim.settle_steps``); with ``swing_lift`` (the env's
   ``sim.swing_lift``) the clock's swing lift is added to them
   (``magwarp.kernels.reference.gait.swing_lift_targets_ref``, with the touchdown press
   of ``touchdown_press``), and with
   ``swing_stride`` its stride (``stride_offset_ref``, ``stride_joint_offsets_ref``);
4. the EPM rule (:mod:`magwarp.deploy.epm`, ``sim`` or ``hardware``) turns the magnet
   commands and contact probabilities into the commanded magnet state and on/off pulses;
5. the clock advances by the control period (float32 sum, as the env's episode time).
   With ``failed_foot_swings_next`` (the env's ``sim.failed_foot_swings_next``) the clock
   runs on a gait time instead, advanced at the start of the next step by
   ``magwarp.kernels.reference.gait.advance_gait_time_failed`` from the pads that report a
   failed hold (``Measurement.pad_failed``), so a failed foot swings next. With
   ``swing_waits_for_touchdown`` (the env's ``sim.swing_waits_for_touchdown``) the gait
   time also holds where a swing window would open while another pad is in the air
   (``Measurement.pad_airborne``; ``magwarp.kernels.reference.gait.hold_for_touchdown``).

Nothing here imports warp or torch.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from magwarp.deploy.epm import EpmRule
from magwarp.errors import MagwarpError
from magwarp.kernels.reference.gait import (
    advance_gait_time_failed,
    hold_for_touchdown,
    stride_joint_offsets_ref,
    stride_offset_ref,
    swing_lift_targets_ref,
)
from magwarp.kernels.reference.observations import (
    ObservationLayout,
    observation_layout,
    raw_observation,
)

METADATA_FORMAT = "magwarp-policy-v1"
OUTPUT_NAMES: tuple[str, ...] = ("actions", "lin_vel", "foot_height", "contact_prob")


class DeployError(MagwarpError):
    """A policy file that is missing, unreadable or not a magwarp export."""


@dataclass(frozen=True)
class PolicyInfo:
    """What the runtime needs from an exported model's metadata."""

    layout: ObservationLayout
    nominal_q: np.ndarray  # (12,) rad
    action_scale: float
    action_clip: float
    control_dt: float  # s
    epm_rule: str  # the training env's rule (the runtime's default)
    release_time: float  # s, hardware rule
    magnet_threshold: float
    contact_threshold: float
    metadata: dict[str, str]
    gravity_feedforward: bool = False
    """Trained with the env's static gravity compensation (docs/env.md): the robot's own
    runtime must add those joint torques; this runtime computes targets and magnets only.
    Exports made before the flag existed read False."""
    settle_steps: int = 0
    """Control steps at an episode's start whose joint targets are the nominal pose
    whatever the policy's joint actions (the env's ``sim.settle_steps``); the magnet
    commands pass. Exports made before the field existed read 0."""
    failed_foot_swings_next: bool = False
    """Trained with the env's ``sim.failed_foot_swings_next``: the runtime's default for the
    gait rule (it then needs ``Measurement.pad_failed``). Older exports read False."""
    swing_waits_for_touchdown: bool = False
    """Trained with the env's ``sim.swing_waits_for_touchdown``: the runtime's default for
    the touchdown wait (it then needs ``Measurement.pad_airborne``). Older exports read
    False."""
    swing_lift: float = 0.0
    """Trained with the env's ``sim.swing_lift`` [m]: the runtime adds the clock's swing
    lift to the joint targets. Older exports read 0."""
    swing_lift_dq: np.ndarray | None = None
    """(12,) joint motion per metre of lift [rad/m] the export was made with."""
    touchdown_press: float = 0.0
    """Trained with the env's ``sim.touchdown_press`` [m]: the landing ankle aims this far
    below the surface around its touchdown (along ``swing_lift_dq``). Older exports read
    0."""
    swing_stride: float = 0.0
    """Trained with the env's ``sim.swing_stride`` [m]: the runtime adds the clock's stride
    to the joint targets. Older exports read 0."""
    stride_relative: bool = False
    """Trained with the env's ``observations.stride_relative``: the runtime observes the
    joint and ankle positions less the stride's offsets. Older exports read False."""
    stride_geometry: dict | None = None
    """The legs the stride's inverse kinematics uses: hip, foot (4, 3), side (4,) and dims
    (offset, thigh, shank, knee_sign), as the export was made."""

    @property
    def lifts(self) -> bool:
        """The swing lift's kernel applies: a lift, a touchdown press or both."""
        return self.swing_lift > 0.0 or self.touchdown_press > 0.0

    @classmethod
    def from_metadata(cls, meta: dict[str, str], source: str = "model") -> PolicyInfo:
        if meta.get("format") != METADATA_FORMAT:
            raise DeployError(f"{source} is not a magwarp policy export (no {METADATA_FORMAT} "
                              "metadata)")  # fmt: skip
        try:
            layout = observation_layout(int(meta["history"]), float(meta["filter_alpha"]),
                                        float(meta["gait_period"]))  # fmt: skip
            info = cls(
                layout=layout,
                nominal_q=np.asarray(json.loads(meta["nominal_q"]), dtype=np.float32),
                action_scale=float(meta["action_scale"]),
                action_clip=float(meta["action_clip"]),
                control_dt=float(meta["control_dt"]),
                epm_rule=meta["epm_rule"],
                release_time=float(meta["hw_release_time"]),
                magnet_threshold=float(meta["magnet_threshold"]),
                contact_threshold=float(meta["contact_threshold"]),
                metadata=dict(meta),
                gravity_feedforward=meta.get("gravity_feedforward", "False") == "True",
                settle_steps=int(meta.get("settle_steps", "0")),
                failed_foot_swings_next=meta.get("failed_foot_swings_next", "False") == "True",
                swing_waits_for_touchdown=meta.get("swing_waits_for_touchdown", "False")
                == "True",
                swing_lift=float(meta.get("swing_lift", "0.0")),
                touchdown_press=float(meta.get("touchdown_press", "0.0")),
                swing_lift_dq=np.asarray(json.loads(meta.get("swing_lift_dq", "[]")),
                                         dtype=np.float32),
                swing_stride=float(meta.get("swing_stride", "0.0")),
                stride_geometry=json.loads(meta.get("stride_geometry", "null")),
                stride_relative=meta.get("stride_relative", "False") == "True",
            )  # fmt: skip
        except (KeyError, ValueError, TypeError) as e:
            raise DeployError(f"{source}: export metadata is incomplete ({e})") from None
        if layout.hash() != meta.get("obs_layout_hash"):
            raise DeployError(
                f"{source}: observation layout hash {meta.get('obs_layout_hash')} does not "
                f"match this magwarp's layout {layout.hash()} for the same settings"
            )
        if info.nominal_q.shape != (12,):
            raise DeployError(f"{source}: nominal_q must hold 12 angles")
        if info.lifts and info.swing_lift_dq.shape != (12,):
            raise DeployError(f"{source}: swing_lift_dq must hold 12 rates")
        if info.swing_stride > 0.0:
            geo = info.stride_geometry
            if not isinstance(geo, dict) or not {"hip", "foot", "side", "dims"} <= geo.keys():
                raise DeployError(f"{source}: swing_stride needs stride_geometry (hip, foot, "
                                  "side, dims)")  # fmt: skip
        return info


class OnnxPolicy:
    """An exported policy in an onnxruntime session (CPU, ``threads`` intra-op threads)."""

    def __init__(self, path: str | Path, threads: int = 1):
        path = Path(path)
        if not path.is_file():
            raise DeployError(f"ONNX policy not found: {path}")
        try:
            import onnxruntime as ort
        except ImportError:
            raise DeployError(
                "onnxruntime is not installed: pip install 'magwarp[export]'"
            ) from None
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = int(threads)
        opts.inter_op_num_threads = 1
        opts.log_severity_level = 3
        try:
            self.session = ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])
        except Exception as e:  # onnxruntime raises its own exception types
            first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
            raise DeployError(f"cannot load ONNX policy {path}: {first[:200]}") from None
        self.path = path
        meta = dict(self.session.get_modelmeta().custom_metadata_map)
        self.info = PolicyInfo.from_metadata(meta, str(path))
        names = [o.name for o in self.session.get_outputs()]
        if tuple(names[: len(OUTPUT_NAMES)]) != OUTPUT_NAMES:
            raise DeployError(f"{path}: outputs {names}, expected {list(OUTPUT_NAMES)}")
        self.input_name = self.session.get_inputs()[0].name

    def __call__(self, obs: np.ndarray) -> dict[str, np.ndarray]:
        """Outputs by name for (B, P) float32 observations."""
        out = self.session.run(
            list(OUTPUT_NAMES), {self.input_name: np.ascontiguousarray(obs, np.float32)}
        )
        return dict(zip(OUTPUT_NAMES, out, strict=True))


@dataclass
class Measurement:
    """Raw signals of B robots at one control step (what the sensors and kinematics give).

    q, qd: (B, 12) joint angles [rad] and velocities [rad/s], order of ``joint_order``;
    gravity_b: (B, 3) unit gravity direction in the base frame (IMU); ang_vel_b: (B, 3)
    base angular velocity, base frame [rad/s]; foot_pos_b: (B, 4, 3) or (B, 12) EPM face
    centres in the base frame [m] (forward kinematics); command: (B, 3) (vx, vy, wz);
    pad_failed: (B, 4) bool, only for ``failed_foot_swings_next``: the pad touched down and
    does not hold (a failed attachment, e.g. from a flux or pull sensor) and has not lifted
    off since, in the state after the previous step; pad_airborne: (B, 4) bool, only for
    ``swing_waits_for_touchdown``: the pad has lifted off past the lift-off height and not
    touched down since, in the state after the previous step.
    """

    q: np.ndarray
    qd: np.ndarray
    gravity_b: np.ndarray
    ang_vel_b: np.ndarray
    foot_pos_b: np.ndarray
    command: np.ndarray
    pad_failed: np.ndarray | None = None
    pad_airborne: np.ndarray | None = None


@dataclass
class SensorNoise:
    """Simulated sensor noise (sim-to-sim only): the env's uniforms (B, n_noise), per-robot
    scale (B,) and orientation bias (B, 3), applied as the env applies them."""

    uniforms: np.ndarray
    scale: np.ndarray
    ori_bias: np.ndarray


@dataclass
class StepOutput:
    """One control step's outputs for B robots."""

    joint_targets: np.ndarray  # (B, 12) rad, for the joint PD controllers
    magnet_on: np.ndarray  # (B, 4) bool, commanded EPM state
    pulses: np.ndarray  # (B, 4) int8: +1 pulse ON, -1 pulse OFF, 0 none
    actions: np.ndarray  # (B, 16) raw policy outputs
    contact_prob: np.ndarray  # (B, 4)
    lin_vel: np.ndarray  # (B, 3) estimated base velocity, heading frame [m/s]
    foot_height: np.ndarray  # (B, 4) estimated face heights [m]
    obs: np.ndarray  # (B, P) float32, the observation fed to the policy


class ClimbRuntime:
    """Control loop state of B robots around one exported ONNX policy.

    Args:
        policy: path of the ``.onnx`` export, or an :class:`OnnxPolicy`.
        num_robots: batch size B (1 on a robot; the env's world count in sim-to-sim).
        epm_rule: ``sim`` or ``hardware`` (None: the rule the policy was trained with).
        threads: onnxruntime intra-op threads.
        failed_foot_swings_next: the gait rule of the env's ``sim.failed_foot_swings_next``
            (None: as the policy was trained); each step then needs ``pad_failed``.
        swing_waits_for_touchdown: the touchdown wait of the env's
            ``sim.swing_waits_for_touchdown`` (None: as the policy was trained); each step
            then needs ``pad_airborne``.
    """

    def __init__(self, policy: str | Path | OnnxPolicy, num_robots: int = 1,
                 epm_rule: str | None = None, threads: int = 1,
                 failed_foot_swings_next: bool | None = None,
                 swing_waits_for_touchdown: bool | None = None):  # fmt: skip
        self.policy = policy if isinstance(policy, OnnxPolicy) else OnnxPolicy(policy, threads)
        info = self.info = self.policy.info
        B, h, P = int(num_robots), info.layout.history, info.layout.proprio_size
        self.num_robots = B
        self.control_dt = info.control_dt
        self.epm = EpmRule(
            B, epm_rule or info.epm_rule, info.control_dt, info.release_time,
            info.magnet_threshold, info.contact_threshold,
        )  # fmt: skip
        self._filtered = info.layout.proprio.filtered_mask()
        self.filt = np.zeros((B, P), dtype=np.float32)
        self.q_hist = np.zeros((B, h, 12), dtype=np.float32)
        self.qd_hist = np.zeros((B, h, 12), dtype=np.float32)
        self.target_hist = np.zeros((B, 2, 12), dtype=np.float32)
        self.time = np.zeros(B, dtype=np.float32)
        self.gait_time = np.zeros(B, dtype=np.float32)
        """The clock's time with ``failed_foot_swings_next`` or ``swing_waits_for_touchdown``
        (else the clock reads ``time``)."""
        self.failed_foot_swings_next = bool(
            info.failed_foot_swings_next if failed_foot_swings_next is None
            else failed_foot_swings_next
        )  # fmt: skip
        self.swing_waits_for_touchdown = bool(
            info.swing_waits_for_touchdown if swing_waits_for_touchdown is None
            else swing_waits_for_touchdown
        )  # fmt: skip
        self.starting = np.ones(B, dtype=bool)
        self.reset()

    def reset(self, mask: np.ndarray | None = None, magnets_on: bool = True) -> None:
        """Start a new episode for the masked robots (all if None): clock 0, previous
        targets nominal, filter and histories restart at the next step, magnets ON."""
        m = np.ones(self.num_robots, dtype=bool) if mask is None else np.asarray(mask, bool)
        self.starting |= m
        self.time[m] = 0.0
        self.gait_time[m] = 0.0
        self.target_hist[m] = self.info.nominal_q
        self.epm.reset(m, on=magnets_on)

    def observe(self, meas: Measurement, noise: SensorNoise | None = None) -> np.ndarray:
        """Assemble and filter the observation (B, P) float32; advances the histories."""
        return self._observe(meas, noise, self._stride(meas))

    def _observe(self, meas: Measurement, noise: SensorNoise | None,
                 stride: tuple[np.ndarray, np.ndarray] | None) -> np.ndarray:  # fmt: skip
        B, layout = self.num_robots, self.info.layout
        q = np.asarray(meas.q, np.float32).reshape(B, 12)
        qd = np.asarray(meas.qd, np.float32).reshape(B, 12)
        foot = np.asarray(meas.foot_pos_b, np.float32).reshape(B, 12)
        if self.info.stride_relative and stride is not None:
            # less the offsets this step's stride gives (the env's _stride_frame)
            off, dq = stride
            q = (q - dq).astype(np.float32)
            off3 = np.zeros((B, 4, 3))
            off3[..., :2] = off
            foot = (foot - off3.reshape(B, 12)).astype(np.float32)
        s = self.starting
        self.q_hist[s] = q[s, None, :]
        self.qd_hist[s] = qd[s, None, :]
        raw = raw_observation(
            layout, q, qd, self.target_hist, self.q_hist, self.qd_hist,
            np.asarray(meas.gravity_b, np.float32).reshape(B, 3),
            np.asarray(meas.ang_vel_b, np.float32).reshape(B, 3),
            foot,
            self.clock_time,
            np.asarray(meas.command, np.float32).reshape(B, 3),
            None if noise is None else noise.uniforms[:, : layout.n_noise],
            1.0 if noise is None else noise.scale,
            None if noise is None else noise.ori_bias,
        )  # fmt: skip
        a = np.float32(layout.alpha)
        raw32 = raw.astype(np.float32)
        blend = ((np.float32(1.0) - a) * self.filt + a * raw32).astype(np.float32)
        keep_raw = s[:, None] | ~self._filtered[None, :]
        self.filt = np.where(keep_raw, raw32, blend)
        self.q_hist[:, 1:] = self.q_hist[:, :-1].copy()
        self.q_hist[:, 0] = q
        self.qd_hist[:, 1:] = self.qd_hist[:, :-1].copy()
        self.qd_hist[:, 0] = qd
        self.starting[:] = False
        return self.filt.copy()

    def _stride(self, meas: Measurement) -> tuple[np.ndarray, np.ndarray] | None:
        """This step's stride (the env's ``sim.swing_stride``): the ankles' (B, 4, 2) offsets
        and the (B, 12) joint offsets that make them; None without the stride."""
        info, geo = self.info, self.info.stride_geometry
        if info.swing_stride <= 0.0:
            return None
        clock = self.clock_time
        settle = (info.settle_steps - 0.5) * self.control_dt
        foot = np.asarray(geo["foot"])
        off = stride_offset_ref(clock, np.asarray(meas.command).reshape(-1, 3), self.time,
                                settle, foot, info.swing_stride)  # fmt: skip
        dq = stride_joint_offsets_ref(off, np.asarray(geo["hip"]), foot,
                                      np.asarray(geo["side"]), tuple(geo["dims"]))  # fmt: skip
        return off, dq

    @property
    def clock_time(self) -> np.ndarray:
        """(B,) float32 time the gait clock reads: the gait time under a gait rule, else
        the episode time."""
        if self.failed_foot_swings_next or self.swing_waits_for_touchdown:
            return self.gait_time
        return self.time

    def _pads(self, meas: Measurement, name: str, rule: str, what: str) -> np.ndarray:
        pads = getattr(meas, name)
        if pads is None:
            raise DeployError(f"{rule} needs Measurement.{name}, {what}")
        pads = np.asarray(pads, dtype=bool)
        if pads.shape != (self.num_robots, 4):
            raise DeployError(f"Measurement.{name} must be ({self.num_robots}, 4), got "
                              f"{pads.shape}")  # fmt: skip
        return pads

    def _advance_gait(self, meas: Measurement) -> None:
        """With a gait rule, the previous step's advance of the gait time, from the pads'
        state after that step: the env advances after its physics, and the runtime learns
        that state from this step's measurement. A robot that starts an episode keeps 0."""
        if not (self.failed_foot_swings_next or self.swing_waits_for_touchdown):
            return
        failed = np.zeros((self.num_robots, 4), dtype=bool)  # no jump without the gait rule
        if self.failed_foot_swings_next:
            failed = self._pads(meas, "pad_failed", "failed_foot_swings_next",
                                "the pads whose attachment failed")  # fmt: skip
        moved = advance_gait_time_failed(self.gait_time, self.control_dt, failed)
        if self.swing_waits_for_touchdown:
            airborne = self._pads(meas, "pad_airborne", "swing_waits_for_touchdown",
                                  "the pads in the air since their lift-off")  # fmt: skip
            moved = hold_for_touchdown(self.gait_time, moved, airborne)
        self.gait_time = np.where(self.starting, self.gait_time, moved).astype(np.float32)

    def step(self, meas: Measurement, noise: SensorNoise | None = None) -> StepOutput:
        """One control step: observation, policy, joint targets, EPM rule, clock."""
        info = self.info
        self._advance_gait(meas)
        stride = self._stride(meas)
        obs = self._observe(meas, noise, stride)
        out = self.policy(obs)
        actions = out["actions"]
        clipped = np.clip(actions[:, :12], -info.action_clip, info.action_clip)
        # the env's test, half a step of margin on its float32 clock
        settle = (info.settle_steps - 0.5) * self.control_dt  # < 0: no settle step
        settling = self.time < np.float32(settle)
        clipped = np.where(settling[:, None], np.float32(0.0), clipped)
        targets = (info.nominal_q + np.float32(info.action_scale) * clipped).astype(np.float32)
        # the observation's previous targets are the policy's own, without the priors (the env's)
        self.target_hist[:, 1] = self.target_hist[:, 0]
        self.target_hist[:, 0] = targets
        if info.lifts:
            clock = self.clock_time
            targets = swing_lift_targets_ref(clock, np.asarray(meas.command).reshape(-1, 3),
                                             self.time, settle, info.swing_lift_dq,
                                             info.swing_lift, targets,
                                             press=info.touchdown_press)  # fmt: skip
        if stride is not None:
            targets = (targets + stride[1]).astype(np.float32)
        on, pulses = self.epm.step(actions[:, 12:16], out["contact_prob"])
        self.time = (self.time + np.float32(self.control_dt)).astype(np.float32)
        return StepOutput(targets, on, pulses, actions, out["contact_prob"], out["lin_vel"],
                          out["foot_height"], obs)  # fmt: skip
