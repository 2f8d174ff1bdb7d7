"""Diagnostic: which episode starts end in a fall, and does the estimator's contact gate matter?

    python scripts/placement_probe.py --policy pretrained --worlds 200 --p-attach 0.85 \\
        --horizon 2 [--contact estimator|sim] [--seed 0] [--json out.json]

Runs one batch of ``--worlds`` episodes of a policy on the wall in the evaluation's env
(``magwarp eval``'s settings and seed) for ``--horizon`` seconds, and counts the falls
grouped by how many feet failed their placement draw at the start and, for the starts
with one failed foot, by which foot failed. ``--contact sim`` hands the adhesion model
the simulator's contact flag in place of the estimator's c~ (the policy still sees its
estimator's outputs), which tells whether the estimator's contact gate causes the falls.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any


def probe(
    policy: str, worlds: int, p_attach: float, horizon_s: float, contact: str, seed: int = 0
) -> dict[str, Any]:
    """Falls of one batch, by failed placement draws and by the single failed foot."""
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

    opts = EvalOptions(episodes=worlds, worlds=worlds, horizon_s=horizon_s,
                       p_attach=(p_attach,), device="cpu", policy=policy, seed=seed)  # fmt: skip
    controller = make_controller(None, policy)
    cfg = eval_env_config(controller.base_env_config(), opts, controller.standing, 90.0, p_attach)
    env = ClimbEnv(cfg)
    controller.bind(env)
    set_condition(env, 90.0, p_attach)
    env.reset()
    failed0 = wp.to_torch(env.adhesion.draw_ok).clone() == 0
    n_failed = failed0.sum(1)
    fell = torch.zeros(worlds, dtype=torch.bool)
    with torch.inference_mode():
        for _ in range(env.max_episode_steps):
            actions, contact_prob, *rest = controller.act(env)
            env.step(actions, contact_prob=contact_prob if contact == "estimator" else None,
                     feedforward=rest[0] if rest else None)  # fmt: skip
            fell |= (env.fell != 0).cpu()
    n_failed, failed0 = n_failed.cpu(), failed0.cpu()
    by_count = {}
    for n in range(5):
        group = n_failed == n
        by_count[str(n)] = {"episodes": int(group.sum()), "fell": int((fell & group).sum())}
    by_foot = {}
    for j, name in enumerate(LEG_NAMES):
        only = (n_failed == 1) & failed0[:, j]
        by_foot[name] = {"episodes": int(only.sum()), "fell": int((fell & only).sum())}
    return {"policy": policy, "worlds": worlds, "p_attach": p_attach, "horizon_s": horizon_s,
            "contact": contact, "seed": seed, "fell": int(fell.sum()),
            "by_failed_placement_draws": by_count, "by_single_failed_foot": by_foot}  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--policy", default="pretrained")
    ap.add_argument("--worlds", type=int, default=200)
    ap.add_argument("--p-attach", type=float, default=0.85)
    ap.add_argument("--horizon", type=float, default=2.0)
    ap.add_argument("--contact", choices=("estimator", "sim"), default="estimator")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    if args.worlds < 1 or not 0.0 <= args.p_attach <= 1.0 or args.horizon <= 0.0:
        print("placement_probe: need --worlds >= 1, --p-attach in [0, 1], --horizon > 0",
              file=sys.stderr)  # fmt: skip
        return 2
    from magwarp.errors import MagwarpError

    try:
        res = probe(args.policy, args.worlds, args.p_attach, args.horizon, args.contact, args.seed)
    except MagwarpError as e:
        print(f"placement_probe: {e}", file=sys.stderr)
        return 2
    print(f"{res['fell']} of {res['worlds']} fell within {res['horizon_s']:g} s "
          f"(contact: {res['contact']})")  # fmt: skip
    for n, g in res["by_failed_placement_draws"].items():
        print(f"  {n} failed placement draws: {g['fell']} of {g['episodes']} fell")
    for foot, g in res["by_single_failed_foot"].items():
        print(f"  only {foot} failed: {g['fell']} of {g['episodes']} fell")
    if args.json is not None:
        args.json.write_text(json.dumps(res, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
