"""magwarp.kernels: batched Warp kernels for magnetic climbing, and their NumPy twins.

Import what you need by name; nothing heavy is imported until it is used::

    from magwarp.kernels import gap_force          # NumPy twin, no warp import
    from magwarp.kernels import adhesion_step      # imports warp on first use

Modules:
    reference.*   NumPy twins (no warp): the behaviour every kernel reproduces.
    adhesion      EPM adhesion: air-gap law, multi-point face, attachment state machine.
    curriculum    gravity rotation theta(t), Prob_attach(t), kappa(t); per-world gravity.
    random        per-world RNG state and uniform draws used by the other kernels.
    rewards       every term of the paper's Table II and the multiplicative total.
    termination   the shared "fell" / "stuck" criteria.
    observations  clock, observation assembly, noise, low-pass filter, histories.
    randomization per-episode domain-randomization draws.
    commands      velocity-command sampling.
    feedforward   static gravity compensation of the stance legs (opt-in joint torques).
    magnets       forced magnet release in the clock's swing windows (a training aid).
    gait          the clock's time: the episode time, or ahead of it to a failed foot's swing;
                  the clock's swing lift and stride of the joint targets.
"""

from __future__ import annotations

import importlib
from typing import Any

# public name -> submodule (relative to this package) that defines it
_EXPORTS: dict[str, str] = {
    # NumPy twins (import no warp)
    "gap_force": "reference.adhesion",
    "gap_force_exponential": "reference.adhesion",
    "face_sample_points": "reference.adhesion",
    "AdhesionConfig": "reference.adhesion",
    "CurriculumSchedule": "reference.curriculum",
    "theta_schedule": "reference.curriculum",
    "prob_attach_schedule": "reference.curriculum",
    "draw_prob_attach_ref": "reference.curriculum",
    "kappa_schedule": "reference.curriculum",
    "gravity_vector": "reference.curriculum",
    # Warp kernels and their launch wrappers
    "AdhesionState": "adhesion",
    "adhesion_step": "adhesion",
    "adhesion_reset": "adhesion",
    "gap_force_wp": "adhesion",
    "curriculum_values": "curriculum",
    "gravity_from_theta": "curriculum",
    "gap_force_params_wp": "adhesion",
    "face_wrench_wp": "adhesion",
    "gap_params_array": "adhesion",
    "rim_poses_wp": "adhesion",
    "scale_points_wp": "adhesion",
    "broadcast_scalar": "curriculum",
    "draw_prob_attach": "curriculum",
    "seed_rng": "random",
    "uniform_fill": "random",
    "seed_rng_ref": "random",
    "uniform_fill_ref": "random",
    "adhesion_enabled": "reference.curriculum",
    "smoothness_enabled": "reference.curriculum",
    "curriculum_phase": "reference.curriculum",
    "adhesion_step_ref": "reference.adhesion",
    "adhesion_reset_ref": "reference.adhesion",
    "new_adhesion_state_ref": "reference.adhesion",
    # observations, randomization, commands
    "ObservationLayout": "reference.observations",
    "observation_layout": "reference.observations",
    "gait_phase": "reference.observations",
    "clock_fraction_f32": "reference.observations",
    "clock_obs": "reference.observations",
    "in_swing": "reference.observations",
    "ObservationConstants": "observations",
    "assemble_observations": "observations",
    "push_history": "observations",
    "reset_history": "observations",
    "gait_clock": "observations",
    "RandomizationRanges": "reference.randomization",
    "sample_domain": "randomization",
    "CommandRanges": "reference.commands",
    "sample_commands": "commands",
    # gravity feed-forward
    "stance_forces": "reference.feedforward",
    "gravity_feedforward_ref": "reference.feedforward",
    "gravity_feedforward": "feedforward",
    # forced magnet release (training exploration aid)
    "forced_release_ref": "reference.magnets",
    "clock_swing_f32": "reference.magnets",
    "forced_release": "magnets",
    # the gait time (a failed foot swings next)
    "advance_gait_time_ref": "reference.gait",
    "advance_gait_time": "gait",
    "swing_lift_targets_ref": "reference.gait",
    "lift_profile_ref": "reference.gait",
    "swing_lift_targets": "gait",
    "stride_targets_ref": "reference.gait",
    "stride_offset_ref": "reference.gait",
    "stride_joint_offsets_ref": "reference.gait",
    "leg_ik": "reference.gait",
    "stride_targets": "gait",
    "stride_offsets": "gait",
    # rewards and termination
    "REWARD_TERMS": "reference.rewards",
    "RewardParams": "reference.rewards",
    "compute_rewards": "rewards",
    "reward_coeffs": "rewards",
    "swing_clearance_contact": "rewards",
    "swing_clearance_contact_ref": "reference.rewards",
    "COEFF_NAMES": "rewards",
    "NUM_JOINTS": "rewards",
    "TerminationParams": "reference.termination",
    "check_termination": "termination",
    # env state glue
    "measure": "state",
    "process_actions": "state",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'magwarp.kernels' has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{module}", __name__), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))
