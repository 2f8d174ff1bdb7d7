"""MPC-guided pretraining: DAgger of the MPC's PD targets and magnets into a checkpoint's actor.

    python scripts/mpc_pretrain.py --from RUN/checkpoints/iter_000450.pt|pretrained --out OUT.pt \
        [--worlds 32] [--rounds 4] [--steps 250] [--epochs 20] [--expert-share 1]
        [--share-decay 0.5] [--p-attach 1] [--iteration K] [--seed 0] [--json PATH]

Builds the env the checkpoint was trained in, on the wall (theta 90 deg) at ``--p-attach``
with the curriculum at ``--iteration`` (default: the checkpoint's) and the env's static
gravity feed-forward on (``env.sim.gravity_feedforward``): with it the MPC's PD targets
alone walk the wall (docs/results.md, "The reward prefers walking"). The MPC is the expert
(its own feed-forward torques are not applied, so the student learns in its own action
space) and ``magwarp.rl.imitation.dagger`` fits the actor's mean to its actions and the
state estimator to the env's targets. Writes ``--out`` atomically: the input checkpoint
with the new actor and estimator, the feed-forward turned on
in its training config (so ``magwarp train --resume`` and ``magwarp eval`` use it) and the
per-round statistics under ``extra["imitation"]``. Bad input: one line on stderr, exit 2.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import sys
import time
from pathlib import Path


def pretrain(src: Path, out: Path, worlds: int, rounds: int, steps: int, epochs: int,
             p_attach: float, iteration: int | None, seed: int, expert_share: float = 1.0,
             share_decay: float = 0.5) -> dict:  # fmt: skip
    from magwarp.config import config_hash
    from magwarp.control.mpc import MPCController, mpc_env_config
    from magwarp.env import ClimbEnv
    from magwarp.evaluation.runner import PolicyController, check_device
    from magwarp.export import resolve_policy
    from magwarp.rl.checkpoint import save_checkpoint_data
    from magwarp.rl.imitation import ImitationSettings, dagger
    from magwarp.train import config_from_json, config_json

    src = resolve_policy(str(src))
    if out.resolve() == src.resolve():
        raise ValueError("--out must differ from --from (the source checkpoint is kept)")
    settings = ImitationSettings(rounds=rounds, steps_per_round=steps, epochs=epochs,
                                 expert_share=expert_share, share_decay=share_decay)  # fmt: skip
    settings.validate()
    check_device("cpu")
    student = PolicyController(src)
    if student.train_env is None:
        raise ValueError(f"{src} has no training config (not written by magwarp train)")
    # the student learns the MPC's targets and gait: no swing lift, the episode's clock
    base = mpc_env_config(student.train_env)
    env_cfg = dataclasses.replace(
        base, num_worlds=worlds, device="cpu", theta_deg=90.0, p_attach=p_attach, seed=seed,
        sim=dataclasses.replace(base.sim, gravity_feedforward=True),
    )  # fmt: skip
    env = ClimbEnv(env_cfg)
    student.bind(env)
    k = int(student.ckpt["iteration"]) if iteration is None else iteration
    env.set_iteration(k)
    env.reset()
    expert = MPCController()
    expert.bind(env)

    def log(row) -> None:
        print(json.dumps(dataclasses.asdict(row)), flush=True)

    t0 = time.perf_counter()
    stats = dagger(student.policy, env, expert, settings, seed=seed, log=log)
    wall = time.perf_counter() - t0

    ckpt = copy.copy(student.ckpt)
    for key, module in (("actor_critic", student.policy.actor_critic),
                        ("estimator", student.policy.estimator)):  # fmt: skip
        ckpt[key] = {k: v.detach().cpu().clone() for k, v in module.state_dict().items()}
    extra = dict(ckpt["extra"])
    cfg = config_from_json(extra["config"])
    env_out = mpc_env_config(cfg.env)
    cfg = dataclasses.replace(cfg, env=dataclasses.replace(
        env_out, sim=dataclasses.replace(env_out.sim, gravity_feedforward=True)))  # fmt: skip
    extra["config"] = config_json(cfg, student.preset or "custom")
    extra["config_hash"] = config_hash(cfg)
    report = {
        "source": str(src),
        "expert": "mpc (PD targets and magnets; its feed-forward torques not applied)",
        "worlds": worlds,
        "iteration": k,
        "p_attach": p_attach,
        "seed": seed,
        "settings": dataclasses.asdict(settings),
        "rounds": [dataclasses.asdict(s) for s in stats],
        "wall_s": wall,
    }
    extra["imitation"] = json.dumps(report)
    ckpt["extra"] = extra
    save_checkpoint_data(out, ckpt)
    return report


def main(argv: list[str] | None = None) -> int:
    from magwarp import scripting

    ap = scripting.OneLineParser(prog="mpc_pretrain", description=__doc__.splitlines()[0])
    ap.add_argument("--from", dest="src", required=True,
                    help="a magwarp train checkpoint, or pretrained")  # fmt: skip
    ap.add_argument("--out", required=True, help="the pretrained checkpoint to write")
    ap.add_argument("--worlds", type=int, default=32)
    ap.add_argument("--rounds", type=int, default=4)
    ap.add_argument("--steps", type=int, default=250, help="control steps per round")
    ap.add_argument("--epochs", type=int, default=20)
    ap.add_argument("--expert-share", type=float, default=1.0,
                    help="probability that the expert acts, first round")  # fmt: skip
    ap.add_argument("--share-decay", type=float, default=0.5,
                    help="factor on --expert-share per round")  # fmt: skip
    ap.add_argument("--p-attach", type=float, default=1.0)
    ap.add_argument("--iteration", type=int, default=None)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", default=None, help="also write the report here")
    a = scripting.parse_or_exit_code(ap, argv)
    if isinstance(a, int):
        return a

    def work() -> dict:
        if a.worlds < 1 or not 0.0 <= a.p_attach <= 1.0:
            raise ValueError("--worlds >= 1 and --p-attach in [0, 1]")
        if a.iteration is not None and a.iteration < 0:
            raise ValueError(f"--iteration must be >= 0, got {a.iteration}")
        return pretrain(Path(a.src), Path(a.out), a.worlds, a.rounds, a.steps, a.epochs,
                        a.p_attach, a.iteration, a.seed, a.expert_share,
                        a.share_decay)  # fmt: skip

    def summary(report: dict) -> str:
        return f"wrote {a.out} ({report['wall_s']:.0f} s)"

    return scripting.report_or_exit_code(ap.prog, work, a.json, summary)


if __name__ == "__main__":
    sys.exit(main())
