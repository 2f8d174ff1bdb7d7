"""Refit a checkpoint's magnet outputs to the gait clock (last actor layer only).

    python scripts/fit_magnet_head.py --policy CKPT.pt|pretrained --out OUT.pt [--worlds 32]
        [--steps 250] [--p-attach 0.85] [--ridge 1e-3] [--seed 0] [--forced-release 1.0]
        [--json PATH]

Builds the env the checkpoint was trained in, on the wall (theta 90 deg) at ``--p-attach``,
with the magnets of a ``--forced-release`` fraction of the worlds (default all) forced off
in the clock's swing windows (``env.exploration.forced_release``: the states a policy that
releases by the clock meets; the other worlds show the states its own commands lead to,
so that the fit cannot lean on the contact estimate alone), runs the policy's mean
actions for ``--steps`` control steps and refits the four magnet rows of the actor's last
layer to the clock's stance/swing indicator (``magwarp.rl.magnet_head``). Joint outputs,
estimator, critic and normalizers are unchanged. Writes ``--out`` atomically, with the
fit's statistics under ``extra["magnet_head"]``. Bad input: one line on stderr, exit 2.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import sys
import time
from pathlib import Path


def refit(src: Path, out: Path, worlds: int, steps: int, p_attach: float, ridge: float,
          seed: int, forced_release: float = 1.0) -> dict:  # fmt: skip
    from magwarp.config import ExplorationSettings
    from magwarp.env import ClimbEnv
    from magwarp.evaluation.runner import PolicyController, check_device
    from magwarp.export import resolve_policy
    from magwarp.rl.checkpoint import save_checkpoint_data
    from magwarp.rl.magnet_head import collect_magnet_samples, fit_magnet_head

    src = resolve_policy(str(src))
    if out.resolve() == src.resolve():
        raise ValueError("--out must differ from --policy (the source checkpoint is kept)")
    check_device("cpu")
    ctl = PolicyController(src)
    if ctl.train_env is None:
        raise ValueError(f"{src} has no training config (not written by magwarp train)")
    env_cfg = dataclasses.replace(
        ctl.train_env, num_worlds=worlds, device="cpu", theta_deg=90.0, p_attach=p_attach,
        seed=seed, exploration=ExplorationSettings(forced_release=forced_release),
    )  # fmt: skip
    env = ClimbEnv(env_cfg, iteration=int(ctl.ckpt["iteration"]))
    ctl.bind(env)
    t0 = time.perf_counter()
    feats, targets = collect_magnet_samples(ctl.policy, env, steps)
    fit = fit_magnet_head(ctl.policy.actor_critic, feats, targets, ridge)
    wall = time.perf_counter() - t0
    ckpt = copy.copy(ctl.ckpt)
    ckpt["actor_critic"] = {k: v.detach().cpu().clone()
                            for k, v in ctl.policy.actor_critic.state_dict().items()}  # fmt: skip
    report = {"source": str(src), "worlds": worlds, "steps": steps, "p_attach": p_attach,
              "ridge": ridge, "seed": seed, "forced_release": forced_release, "wall_s": wall,
              **dataclasses.asdict(fit)}  # fmt: skip
    ckpt["extra"] = {**ckpt["extra"], "magnet_head": json.dumps(report)}
    save_checkpoint_data(out, ckpt)
    return report


def main(argv: list[str] | None = None) -> int:
    from magwarp import scripting

    ap = scripting.OneLineParser(prog="fit_magnet_head", description=__doc__.splitlines()[0])
    ap.add_argument("--policy", required=True, help="a magwarp train checkpoint, or pretrained")
    ap.add_argument("--out", required=True, help="the checkpoint to write")
    ap.add_argument("--worlds", type=int, default=32)
    ap.add_argument("--steps", type=int, default=250, help="control steps of samples")
    ap.add_argument("--p-attach", type=float, default=0.85)
    ap.add_argument("--ridge", type=float, default=1e-3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--forced-release", type=float, default=1.0,
                    help="fraction of the worlds whose swing magnets are forced off")  # fmt: skip
    ap.add_argument("--json", default=None, help="also write the report here")
    a = scripting.parse_or_exit_code(ap, argv)
    if isinstance(a, int):
        return a

    def work() -> dict:
        if (a.worlds < 1 or a.steps < 1 or not 0.0 <= a.p_attach <= 1.0 or a.ridge < 0.0
                or not 0.0 <= a.forced_release <= 1.0):  # fmt: skip
            raise ValueError("--worlds and --steps >= 1, --p-attach and --forced-release in "
                             "[0, 1], --ridge >= 0")  # fmt: skip
        return refit(Path(a.policy), Path(a.out), a.worlds, a.steps, a.p_attach, a.ridge,
                     a.seed, a.forced_release)  # fmt: skip

    return scripting.report_or_exit_code(ap.prog, work, a.json, lambda r: (
        f"wrote {a.out}: swing windows commanded off {r['swing_off_before']:.1%} -> "
        f"{r['swing_off_after']:.1%}, accuracy {r['accuracy_before']:.1%} -> "
        f"{r['accuracy_after']:.1%} ({r['samples']} samples, {r['wall_s']:.0f} s)"))  # fmt: skip


if __name__ == "__main__":
    sys.exit(main())
