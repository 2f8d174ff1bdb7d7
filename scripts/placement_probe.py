"""Diagnostic: which episode starts end in a fall, and does the estimator's contact gate matter?

    python scripts/placement_probe.py [--policy pretrained | --controller mpc] --worlds 200 \\
        --p-attach 0.85 --horizon 2 [--contact estimator|sim] [--seed 0] [--set KEY=VALUE] \\
        [--json out.json]

Runs one batch of ``--worlds`` episodes of a policy on the wall in the evaluation's env
(``magwarp eval``'s settings and seed) for ``--horizon`` seconds, and counts the falls
grouped by how many feet failed their placement draw at the start and, for the starts
with one failed foot, by which foot failed. ``--contact sim`` hands the adhesion model
the simulator's contact flag in place of the estimator's c~ (the policy still sees its
estimator's outputs), which tells whether the estimator's contact gate causes the falls.
It also reports when each fall came and which leg the gait clock had in its swing window
then, and, for the starts with one failed foot, when that foot first attached (its
redraw at a later touchdown), and how high each leg's swings go: per world, the highest
its foot's lowest point rose while the clock had it in a swing window (before any fall),
as quartiles over the worlds, beside the lift-off height that re-arms a draw, and the
share of each leg's swing-window steps with its EPM on and with its foot in contact.
``--set`` overrides the evaluation env as in ``magwarp
eval`` (``--set sim.settle_steps=10``).
"""

from __future__ import annotations

import sys
from typing import Any


def probe(
    policy: str,
    worlds: int,
    p_attach: float,
    horizon_s: float,
    contact: str,
    seed: int = 0,
    overrides: tuple[str, ...] = (),
    controller: str | None = None,
) -> dict[str, Any]:
    """Falls of one batch, by failed placement draws, by the single failed foot and by the
    leg in swing when they came; the single failed foot's first attachment; each leg's
    highest swing and its swing-window steps with the EPM on and in contact."""
    import numpy as np
    import torch
    import warp as wp

    from magwarp.env import ClimbEnv
    from magwarp.evaluation.runner import (
        EvalOptions,
        eval_env_config,
        make_controller,
        set_condition,
    )
    from magwarp.robot import LEG_NAMES

    if controller is not None:
        policy = None
    opts = EvalOptions(episodes=worlds, worlds=worlds, horizon_s=horizon_s,
                       p_attach=(p_attach,), device="cpu", controller=controller,
                       policy=policy, seed=seed, overrides=tuple(overrides))  # fmt: skip
    ctrl = make_controller(controller, policy)
    cfg = eval_env_config(ctrl.base_env_config(), opts, ctrl.standing, 90.0, p_attach)
    env = ClimbEnv(cfg)
    ctrl.bind(env)
    set_condition(env, 90.0, p_attach)
    env.reset()
    failed0 = (wp.to_torch(env.adhesion.draw_ok) == 0).cpu()
    n_failed = failed0.sum(1)
    attached = wp.to_torch(env.adhesion.attached)
    never = env.max_episode_steps  # step counters, on the device until the end
    fell_step = torch.full((worlds,), never, dtype=torch.int64, device=attached.device)
    attach_step = torch.full((worlds, len(LEG_NAMES)), never, dtype=torch.int64,
                             device=attached.device)  # fmt: skip
    # the clock's swing flags at the fall (the env's clock: it may run ahead of ep_time)
    swing_now = wp.to_torch(env.buf.swing)
    swing_at_fall = torch.zeros_like(swing_now)
    min_gap = wp.to_torch(env.adhesion.min_gap)
    swing_top = torch.zeros(worlds, len(LEG_NAMES), device=attached.device)
    # per leg, over the live worlds' swing-window steps: how many, with the EPM on, in contact
    epm_on, touching = wp.to_torch(env.adhesion.epm_on), wp.to_torch(env.adhesion.contact)
    swing_counts = torch.zeros(3, len(LEG_NAMES), device=attached.device)
    with torch.inference_mode():
        for k in range(env.max_episode_steps):
            actions, contact_prob, *rest = ctrl.act(env)
            env.step(actions, contact_prob=contact_prob if contact == "estimator" else None,
                     feedforward=rest[0] if rest else None)  # fmt: skip
            fell_now = (env.fell != 0) & (fell_step == never)
            fell_step = torch.where(fell_now, torch.full_like(fell_step, k + 1), fell_step)
            swing_at_fall = torch.where(fell_now.unsqueeze(1), swing_now, swing_at_fall)
            alive = (fell_step == never).unsqueeze(1)
            # the step's swing window and gap, from before this step's resets
            lifting = alive & (swing_now != 0)
            swing_top = torch.where(lifting, torch.maximum(swing_top, min_gap), swing_top)
            swing_counts += torch.stack([lifting, lifting & (epm_on != 0),
                                         lifting & (touching != 0)]).sum(1)  # fmt: skip
            # a fallen world is reset (placed anew): only its first episode counts
            live = alive & (attached != 0) & (attach_step == never)
            attach_step = torch.where(live, torch.full_like(attach_step, k + 1), attach_step)
    fell_step, attach_step = fell_step.cpu(), attach_step.cpu()  # the one host read
    swing_top_mm = swing_top.cpu().double().numpy() * 1000.0
    n_swing, n_on, n_touch = swing_counts.cpu().double().numpy()
    swing_at_fall = swing_at_fall.cpu().numpy() != 0
    fell = fell_step < never
    dt = float(env.control_dt)
    fell_t = fell_step[fell].double().numpy() * dt
    swing = swing_at_fall[fell.numpy()]  # (falls, 4): the leg in swing then
    by_swing = {name: int(swing[:, j].sum()) for j, name in enumerate(LEG_NAMES)}
    by_swing["none"] = int((~swing.any(axis=1)).sum())
    by_count = {}
    for n in range(len(LEG_NAMES) + 1):
        group = n_failed == n
        by_count[str(n)] = {"episodes": int(group.sum()), "fell": int((fell & group).sum())}
    by_foot = {}
    for j, name in enumerate(LEG_NAMES):
        only = (n_failed == 1) & failed0[:, j]
        first = attach_step[only, j]
        redrawn = first[first < never].double().numpy() * dt
        top = swing_top_mm[only.numpy(), j]
        by_foot[name] = {"episodes": int(only.sum()), "fell": int((fell & only).sum()),
                         "attached_later": int(redrawn.size),
                         "median_first_attach_s": round(float(np.median(redrawn)), 3)
                         if redrawn.size else None,
                         "median_swing_top_mm": round(float(np.median(top)), 2)
                         if top.size else None}  # fmt: skip
    per = np.maximum(n_swing, 1.0)
    swing_steps = {name: {"steps": int(n_swing[j]), "epm_on": round(float(n_on[j] / per[j]), 4),
                          "in_contact": round(float(n_touch[j] / per[j]), 4)}
                   for j, name in enumerate(LEG_NAMES)}  # fmt: skip
    quartiles = {name: [round(float(v), 2) for v in np.quantile(swing_top_mm[:, j],
                                                                (0.25, 0.5, 0.75))]
                 for j, name in enumerate(LEG_NAMES)}  # fmt: skip
    return {"policy": policy, "controller": controller, "worlds": worlds, "p_attach": p_attach,
            "horizon_s": horizon_s,
            "contact": contact, "seed": seed, "overrides": list(overrides),
            "fell": int(fell.sum()), "fall_times_s": sorted(round(float(t), 3) for t in fell_t),
            "falls_by_leg_in_swing": by_swing,
            "liftoff_height_mm": round(cfg.adhesion.liftoff_height * 1000.0, 3),
            "swing_top_mm_quartiles": quartiles,
            "swing_window_steps": swing_steps,
            "by_failed_placement_draws": by_count, "by_single_failed_foot": by_foot}  # fmt: skip


def summary(res: dict[str, Any]) -> str:
    """The report as lines for the terminal."""
    lines = [f"{res['fell']} of {res['worlds']} fell within {res['horizon_s']:g} s "
             f"(contact: {res['contact']})"]  # fmt: skip
    for n, g in res["by_failed_placement_draws"].items():
        lines.append(f"  {n} failed placement draws: {g['fell']} of {g['episodes']} fell")
    for foot, g in res["by_single_failed_foot"].items():
        when = g["median_first_attach_s"]
        later = f", attached later in {g['attached_later']} (median {when} s)" if when else ""
        lines.append(f"  only {foot} failed: {g['fell']} of {g['episodes']} fell{later}")
    swing = ", ".join(f"{leg} {n}" for leg, n in res["falls_by_leg_in_swing"].items())
    lines.append(f"  falls by the leg in its swing window then: {swing}")
    tops = ", ".join(f"{leg} {q[0]:g} / {q[1]:g} / {q[2]:g}"
                     for leg, q in res["swing_top_mm_quartiles"].items())  # fmt: skip
    lines.append(f"  highest swing per world [mm], quartiles (lift-off "
                 f"{res['liftoff_height_mm']:g} mm): {tops}")  # fmt: skip
    share = ", ".join(f"{leg} {g['epm_on']:.0%} / {g['in_contact']:.0%}"
                      for leg, g in res["swing_window_steps"].items())  # fmt: skip
    lines.append(f"  swing-window steps with the EPM on / in contact: {share}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    from magwarp import scripting

    ap = scripting.OneLineParser(prog="placement_probe", description=__doc__.splitlines()[0])
    ap.add_argument("--policy", default="pretrained")
    ap.add_argument("--controller", choices=("hold", "mpc"), default=None,
                    help="probe this controller instead of --policy")  # fmt: skip
    ap.add_argument("--worlds", type=int, default=200)
    ap.add_argument("--p-attach", type=float, default=0.85)
    ap.add_argument("--horizon", type=float, default=2.0)
    ap.add_argument("--contact", choices=("estimator", "sim"), default="estimator")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--json", default=None)
    a = scripting.parse_or_exit_code(ap, argv)
    if isinstance(a, int):
        return a

    def work() -> dict[str, Any]:
        if a.worlds < 1 or not 0.0 <= a.p_attach <= 1.0 or a.horizon <= 0.0:
            raise ValueError("need --worlds >= 1, --p-attach in [0, 1], --horizon > 0")
        return probe(
            a.policy, a.worlds, a.p_attach, a.horizon, a.contact, a.seed,
            tuple(a.overrides), a.controller,
        )  # fmt: skip

    return scripting.report_or_exit_code(ap.prog, work, a.json, summary)


if __name__ == "__main__":
    sys.exit(main())
