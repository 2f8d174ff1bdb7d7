"""Evaluate the MPC baseline with changed tuning: ``python -m magwarp.control.tune``.

``magwarp eval --controller mpc`` always runs the default :class:`MPCConfig`; this runs the
same episodes (the evaluation runner's env setup, batches and metrics) with ``--set
key=value`` overrides of MPCConfig fields (and ``--env key=value`` overrides of the env, as
``magwarp eval --set`` takes them, e.g. a fixed command), so every tuning figure in
docs/mpc.md can be reproduced::

    python -m magwarp.control.tune --episodes 32 --seed 4 --set max_travel=0.14
    python -m magwarp.control.tune --episodes 4 --horizon 4 --set max_travel=0.2 \
        --env commands.vx=0.3,0.3 --env commands.vy=0,0 --env commands.wz=0,0
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
import typing
from typing import Any

from magwarp.control.mpc import MPCConfig
from magwarp.errors import ConfigError, MagwarpError


def parse_overrides(items: list[str]) -> dict[str, Any]:
    """``["key=value", ...]`` -> typed MPCConfig overrides; ConfigError on bad input."""
    hints = typing.get_type_hints(MPCConfig)
    out: dict[str, Any] = {}
    for item in items:
        key, sep, text = item.partition("=")
        key, text = key.strip(), text.strip()
        if not sep or key not in hints:
            known = ", ".join(f.name for f in dataclasses.fields(MPCConfig))
            raise ConfigError(f"--set {item!r}: expected key=value with key one of: {known}")
        kind = hints[key]
        try:
            if kind is bool:
                if text.lower() not in ("true", "false", "1", "0"):
                    raise ValueError
                out[key] = text.lower() in ("true", "1")
            elif kind is int:
                out[key] = int(text)
            elif kind is float:
                out[key] = float(text)
            else:  # tuple[float, ...]
                out[key] = tuple(float(v) for v in text.split(",") if v.strip())
        except ValueError:
            raise ConfigError(f"--set {key}: cannot read {text!r} as {kind}") from None
    return out


def run(args: argparse.Namespace) -> dict[str, Any]:
    from magwarp.control.mpc import MPCController
    from magwarp.evaluation.metrics import summarize
    from magwarp.evaluation.runner import (
        EvalOptions,
        check_device,
        eval_env_config,
        run_condition,
        set_condition,
        validate,
    )

    overrides = parse_overrides(args.set or [])
    try:
        config = MPCConfig(**overrides)
    except TypeError as e:
        raise ConfigError(str(e)) from None
    opts = EvalOptions(episodes=args.episodes, horizon_s=args.horizon, p_attach=(args.p_attach,),
                       theta_deg=(args.theta,), device=args.device, worlds=args.worlds,
                       seed=args.seed, overrides=tuple(args.env or ()))  # fmt: skip
    validate(opts)
    controller = MPCController(config)
    cfg = eval_env_config(controller.base_env_config(), opts, False, args.theta, args.p_attach)
    check_device(args.device)
    from magwarp.env import ClimbEnv

    env = ClimbEnv(cfg)
    controller.bind(env)
    set_condition(env, args.theta, args.p_attach)
    t0 = time.perf_counter()
    logs = run_condition(env, controller, args.episodes)
    horizon = env.max_episode_steps * env.control_dt
    result = summarize(logs, p_attach=args.p_attach, theta_deg=args.theta, horizon_s=horizon)
    return {"set": overrides, "wall_s": time.perf_counter() - t0, "worlds": env.num_worlds,
            "result": result, **controller.describe()}  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m magwarp.control.tune", description=__doc__)
    ap.add_argument("--episodes", type=int, default=32)
    ap.add_argument("--worlds", type=int, default=None)
    ap.add_argument("--horizon", type=float, default=10.0)
    ap.add_argument("--theta", type=float, default=90.0)
    ap.add_argument("--p-attach", type=float, default=1.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--set", action="append", metavar="KEY=VALUE", help="MPCConfig field")
    ap.add_argument("--env", action="append", metavar="KEY=VALUE",
                    help="env field, as magwarp eval --set takes it")  # fmt: skip
    ap.add_argument("--json", metavar="PATH", help="also write the summary as JSON")
    args = ap.parse_args(argv)
    try:
        doc = run(args)
    except MagwarpError as e:
        print(f"magwarp: error: {e}", file=sys.stderr)
        return 2
    r = doc["result"]
    rmse = r["vel_rmse"]
    print(f"set={doc['set']} seed={args.seed} p_attach={args.p_attach:g} theta={args.theta:g}: "
          f"early term {100 * r['early_termination_rate']:.1f} % "
          f"({r['terminations']['fell']} fell, {r['terminations']['stuck']} stuck of "
          f"{r['episodes']}), vel RMSE {rmse['mean']:.4f} +- {rmse['std']:.4f}, retention "
          f"{100 * r['retention']['mean']:.2f} %, {doc['wall_s']:.0f} s")  # fmt: skip
    from magwarp.evaluation.report import diagnostic_lines, write_json

    for line in diagnostic_lines({"results": [r]}):
        print(f"  {line}")
    if args.json:

        write_json(doc, args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
