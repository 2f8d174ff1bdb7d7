"""The training reward a controller earns on the wall or floor (a diagnostic; docs/results.md).

    python scripts/reward_probe.py --controller policy|mpc|mpc-no-ff|mpc-static-ff|policy-clock \
        [--policy PATH|pretrained] [--iteration K] [--worlds 16] [--seconds 5] [--p-attach 1] \
        [--theta 90]

Builds the env a policy was trained in (``--policy``, default the shipped one), pins it to
the wall (or the inclination ``--theta`` in degrees, 0 = floor) at ``--p-attach``, sets
the curriculum to ``--iteration`` (default: the checkpoint's, so kappa and the smoothness
terms are what training saw last), runs one episode per world and prints the mean reward
per step, the mean return, the mean episode length and every reward term's mean per step
over the live steps. ``mpc-no-ff`` is the MPC without its feed-forward torques (PD targets
only, the policy's action space); ``mpc-static-ff`` replaces the MPC's QP forces by the
minimum-norm static equilibrium of gravity over the stance feet (sum f = -m g, sum r x f =
0: no dynamics, no friction or adhesion limits), the simplest feed-forward an env could
give a policy; ``policy-clock`` takes the magnet commands from the gait clock (``magwarp
eval --magnets clock``); ``--gravity-feedforward`` turns on the env's own static gravity
compensation (with ``mpc-no-ff``: the MPC's PD targets on top of it); ``--contact
estimator`` makes the magnets' contact recognition use the policy's estimator (as the
policy's own rollouts do) instead of the controller's (the geometric contact for the MPC);
``--action-noise S`` adds white Gaussian noise of std S (action units) to the 12 joint
actions every step, as PPO's exploration does (the shipped policy's std is ~0.11); ``--set
KEY=VALUE`` overrides an env field (docs/config.md names without the ``env.`` prefix, e.g.
``adhesion.approach_limit_in_contact=false``); ``--mpc-set KEY=VALUE`` overrides an
``MPCConfig`` field of the MPC controllers, as ``python -m magwarp.control.tune --set``
does (e.g. ``max_travel=0.2``). The report includes the deepest point of an attached foot
below the surface over the live control steps. Bad input: one line on stderr, exit code 2.
"""

from __future__ import annotations

import dataclasses
import sys

import numpy as np

CONTROLLERS = ("policy", "mpc", "mpc-no-ff", "mpc-static-ff", "policy-clock")


class _NoFeedforward:
    """A controller's actions without its feed-forward torques."""

    def __init__(self, inner) -> None:
        self.inner = inner

    def bind(self, env) -> None:
        self.inner.bind(env)

    def act(self, env):
        actions, contact, *_ = self.inner.act(env)
        return actions, contact


def static_equilibrium_forces(r: np.ndarray, stance: np.ndarray, weight: np.ndarray) -> np.ndarray:
    """Minimum-norm foot forces (W, 4, 3) with sum f = weight and sum r x f = 0.

    ``r``: (W, 4, 3) feet minus COM; ``stance``: (W, 4) bool; ``weight``: (W, 3) the force
    the feet must supply (-m g). Swing feet get zero. The env kernel's NumPy twin without
    damping: exact, and solvable because the MPC always has three or four stance feet.
    """
    from magwarp.kernels.reference.feedforward import stance_forces

    return stance_forces(r, np.zeros((r.shape[0], 3)), weight, stance, damping=0.0)


def _static_mpc(config=None):
    from magwarp.control.mpc import MPCController

    class StaticEquilibriumMPC(MPCController):
        def _solve(self, rpy, com, omega, v_com, rot, yaw, wz, cmd, ankle_w, swing0, bounds,
                   gravity) -> None:  # fmt: skip
            feet = np.where(swing0[..., None], self.foothold, ankle_w)
            f = static_equilibrium_forces(feet - com[:, None, :], ~swing0,
                                          -self.mpc.p.mass * gravity)  # fmt: skip
            self.plan = np.repeat(f[:, None], self.cfg.horizon, axis=1)
            self.plan_age[:] = 0

    return StaticEquilibriumMPC(config)


def probe(controller: str, policy: str, iteration: int | None, worlds: int, seconds: float,
          p_attach: float, gravity_feedforward: bool = False,
          contact_source: str = "controller", action_noise: float = 0.0,
          overrides: tuple[str, ...] = (), theta_deg: float = 90.0,
          mpc_overrides: tuple[str, ...] = ()) -> dict:  # fmt: skip
    import torch
    import warp as wp

    from magwarp.env import ClimbEnv
    from magwarp.evaluation.runner import (
        ClockMagnets,
        EvalOptions,
        check_device,
        eval_env_config,
        make_controller,
    )

    pol = make_controller(None, policy)
    opts = EvalOptions(policy=policy, episodes=worlds, worlds=worlds, device="cpu",
                       horizon_s=seconds)  # fmt: skip
    cfg = eval_env_config(pol.base_env_config(), opts, False, theta_deg, p_attach)
    if gravity_feedforward:  # the env's static gravity compensation (docs/env.md)
        cfg = dataclasses.replace(cfg, sim=dataclasses.replace(cfg.sim, gravity_feedforward=True))
    if overrides:
        from magwarp.config import apply_overrides

        cfg = apply_overrides(cfg, list(overrides))
    check_device("cpu")
    from magwarp.control.mpc import MPCConfig, MPCController, mpc_env_config
    from magwarp.control.tune import parse_overrides

    if controller.startswith("mpc"):  # the policy's reward, the MPC's own gait
        cfg = mpc_env_config(cfg)

    mpc_config = MPCConfig(**parse_overrides(list(mpc_overrides)))
    env = ClimbEnv(cfg)
    ctl = {
        "policy": lambda: pol,
        "policy-clock": lambda: ClockMagnets(pol),
        "mpc": lambda: MPCController(mpc_config),
        "mpc-no-ff": lambda: _NoFeedforward(MPCController(mpc_config)),
        "mpc-static-ff": lambda: _static_mpc(mpc_config),
    }[controller]()
    ctl.bind(env)
    if controller.startswith("mpc"):
        pol.bind(env)  # the layout check, so that the reward is the policy's env's
    k = int(pol.ckpt["iteration"]) if iteration is None else iteration
    env.set_conditions(theta_deg, p_attach, seed=0)
    env.set_iteration(k)
    env.reset()
    W, T = env.num_worlds, env.max_episode_steps
    alive = torch.ones(W, dtype=torch.bool)
    ret = torch.zeros(W, dtype=torch.float64)
    steps = torch.zeros(W, dtype=torch.int64)
    terms = torch.zeros(len(env.term_names), dtype=torch.float64)
    noise_gen = torch.Generator().manual_seed(0)
    min_gap, attached = wp.to_torch(env.adhesion.min_gap), wp.to_torch(env.adhesion.attached)
    lowest = torch.tensor(0.0)  # lowest face point of an attached foot [m], <= 0
    with torch.inference_mode():
        for _ in range(T):
            actions, contact, *rest = ctl.act(env)
            if action_noise > 0.0:
                actions = actions.clone()
                actions[:, :12] += action_noise * torch.randn(
                    W, 12, generator=noise_gen).to(actions.device)  # fmt: skip
            if contact_source == "estimator" and contact is None:  # a policy's already is
                contact = pol.policy.act_inference(env.obs)[1]
            _, reward, done, extras = env.step(actions, contact_prob=contact,
                                               feedforward=rest[0] if rest else None)  # fmt: skip
            held = (attached == 1) & alive[:, None]
            lowest = torch.minimum(lowest, torch.where(held, min_gap, 0.0).min())
            live = alive.to(torch.float64)
            ret += reward.to(torch.float64) * live
            steps += alive.to(torch.int64)
            terms += (extras["terms"].to(torch.float64) * live[:, None]).sum(0)
            alive &= done == 0
            if not bool(alive.any()):
                break
    n = max(int(steps.sum()), 1)
    return {
        "controller": controller,
        "policy": policy,
        "iteration": k,
        "p_attach": p_attach,
        "theta_deg": theta_deg,
        "gravity_feedforward": bool(env.cfg.sim.gravity_feedforward),
        "contact": contact_source,
        "action_noise": action_noise,
        "overrides": list(overrides),
        "mpc_overrides": list(mpc_overrides),
        "deepest_attached_foot_mm": -1e3 * float(lowest),
        "worlds": W,
        "horizon_s": T * env.control_dt,
        "mean_reward_per_step": float(ret.sum()) / n,
        "mean_return": float(ret.mean()),
        "mean_episode_steps": float(steps.to(torch.float64).mean()),
        "terms_per_step": {
            name: float(v) / n for name, v in zip(env.term_names, terms, strict=True)
        },
    }


def main(argv: list[str] | None = None) -> int:
    from magwarp import scripting

    ap = scripting.OneLineParser(prog="reward_probe", description=__doc__.splitlines()[0])
    ap.add_argument("--controller", choices=CONTROLLERS, default="policy")
    ap.add_argument("--policy", default="pretrained")
    ap.add_argument("--iteration", type=int, default=None)
    ap.add_argument("--worlds", type=int, default=16)
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--p-attach", type=float, default=1.0)
    ap.add_argument("--theta", type=float, default=90.0, help="inclination [deg], 0 = floor")
    ap.add_argument("--gravity-feedforward", action="store_true",
                    help="turn on the env's static gravity compensation")  # fmt: skip
    ap.add_argument("--contact", choices=("controller", "estimator"), default="controller",
                    help="what the magnets' contact recognition uses")  # fmt: skip
    ap.add_argument("--action-noise", type=float, default=0.0,
                    help="std of white noise on the joint actions (action units)")  # fmt: skip
    ap.add_argument("--set", dest="overrides", action="append", default=[],
                    metavar="KEY=VALUE", help="override an env field (repeatable)")  # fmt: skip
    ap.add_argument("--mpc-set", dest="mpc_overrides", action="append", default=[],
                    metavar="KEY=VALUE", help="an MPCConfig field (repeatable)")  # fmt: skip
    ap.add_argument("--json", default=None)
    a = scripting.parse_or_exit_code(ap, argv)
    if isinstance(a, int):
        return a

    def work() -> dict:
        if a.worlds < 1 or a.seconds <= 0 or not 0.0 <= a.p_attach <= 1.0:
            raise ValueError("--worlds >= 1, --seconds > 0 and --p-attach in [0, 1]")
        if not 0.0 <= a.theta <= 180.0:
            raise ValueError(f"--theta must be in [0, 180] degrees, got {a.theta}")
        if a.iteration is not None and a.iteration < 0:
            raise ValueError(f"--iteration must be >= 0, got {a.iteration}")
        if not a.action_noise >= 0.0:
            raise ValueError(f"--action-noise must be >= 0, got {a.action_noise}")
        return probe(a.controller, a.policy, a.iteration, a.worlds, a.seconds, a.p_attach,
                     a.gravity_feedforward, a.contact, a.action_noise,
                     tuple(a.overrides), a.theta, tuple(a.mpc_overrides))  # fmt: skip

    return scripting.report_or_exit_code(ap.prog, work, a.json)


if __name__ == "__main__":
    sys.exit(main())
