"""Throughput benchmark behind ``magwarp bench`` (issue 6; docs/performance.md).

For each world count N, on one model (one :class:`~magwarp.env.ClimbEnv`), three loops
are timed:

(a) **physics**: bare Newton physics of the robot with fixed joint targets,
    ``solver.step`` x ``decimation`` on the env's own model, solver, states and control,
    captured in one Warp graph exactly as the env captures its step (no adhesion, no
    rewards, no observations, no resets);
(b) **env**: the full ``env.step`` (the captured step graph plus the per-step
    randomization write outside it) with fixed actions;
(c) **env + policy**: ``env.step`` fed by a freshly initialised
    :class:`~magwarp.rl.ConcurrentPolicy` (``act_inference`` on ``env.obs``, its contact
    probability passed to the step), under ``torch.inference_mode``; with ``policy`` a
    trained checkpoint instead, in the env it was trained in (its commands, randomization
    and solver settings), so that (c) has the load of a trained gait on the wall.

All three are reported in world-steps/s counted as control steps x worlds, so (b)/(a) is
like-for-like; physics substeps/s is (a) x decimation. Fixed actions hold the nominal
pose with the magnets on; with the default ``theta = 0`` (floor) the robot stands on
four feet in (a) and (b), so both see the same contact configuration.

On CUDA, :func:`sync_check` looks for host synchronisation inside one env step (see its
docstring for what it can and cannot see).
"""

from __future__ import annotations

import contextlib
import json
import os
import platform
import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from magwarp.errors import ConfigError, MagwarpError


class BenchOutputError(MagwarpError):
    """A ``--json`` path that cannot be written."""


@dataclass
class BenchResult:
    """Throughput of one world count; rates in world-steps/s (control steps x worlds)."""

    worlds: int
    physics_steps_per_s: float
    env_steps_per_s: float
    env_policy_steps_per_s: float
    ratio: float
    """env_steps_per_s / physics_steps_per_s."""
    physics_substeps_per_s: float
    """physics_steps_per_s x decimation."""
    policy_ms_per_step: float
    """Time of ``act_inference`` alone per control step (all worlds) [ms]."""
    steps: int
    """Timed control steps per loop."""
    build_s: float
    solver_iterations: dict[str, float] = field(default_factory=dict)
    """Mean MuJoCo solver iterations over worlds at the last substep of each loop
    (``physics``, ``env``, ``env_policy``): the solver's cost depends on the state."""
    solver_iterations_max: dict[str, float] = field(default_factory=dict)
    """The same, maximum over worlds: on CUDA every world waits for the slowest one
    (the solver loops while any world has not converged), so this sets the cost."""
    solver_load: dict[str, float] = field(default_factory=dict)
    """(c)'s solver load, sampled after its timed loop over as many untimed steps (the
    last substep of each): ``slowest_mean``, the mean over those substeps of the slowest
    world's iterations, which is what a CUDA substep pays; ``capped_fraction``, the share of
    them whose slowest world stops at the cap ``cap`` (``sim.solver_iterations``)."""
    policy: str | None = None
    """The checkpoint behind (c), or None for a fresh policy."""
    sync: dict[str, Any] | None = field(default=None)
    """CUDA only: the :func:`sync_check` report."""


def parse_worlds(text: str) -> list[int]:
    """``"16,64"`` -> [16, 64] (ConfigError unless every entry is an integer >= 1)."""
    out = []
    for part in (p.strip() for p in str(text).split(",")):
        if not part:
            continue
        try:
            n = int(part)
        except ValueError:
            msg = f"--worlds: expected comma-separated integers, got {text!r}"
            raise ConfigError(msg) from None
        if n < 1:
            raise ConfigError(f"--worlds must be >= 1, got {n}")
        out.append(n)
    if not out:
        raise ConfigError(f"--worlds: expected comma-separated integers, got {text!r}")
    return out


def card_name(device: str) -> str:
    """The GPU's name, or the CPU model from /proc/cpuinfo (with the core count)."""
    if device.startswith("cuda"):
        import warp as wp

        return str(wp.get_device(device).name)
    model = platform.processor() or platform.machine()
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    return f"{model} ({os.cpu_count()} logical CPUs)"


def check_json_path(path: Path) -> None:
    """BenchOutputError unless ``path`` can be written (checked before the long run)."""
    if path.is_dir():
        raise BenchOutputError(f"cannot write --json {path}: is a directory")
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        raise BenchOutputError(f"cannot write --json {path}: folder {parent} does not exist")
    if not os.access(parent, os.W_OK) or (path.exists() and not os.access(path, os.W_OK)):
        raise BenchOutputError(f"cannot write --json {path}: permission denied")


def _sync(device: str) -> None:
    import warp as wp

    wp.synchronize_device(device)


def _timed(fn: Callable[[], None], steps: int, device: str) -> float:
    """Seconds for ``steps`` calls of ``fn`` (device synchronised before and after)."""
    _sync(device)
    t0 = time.perf_counter()
    for _ in range(steps):
        fn()
    _sync(device)
    return time.perf_counter() - t0


def physics_step_fn(env) -> Callable[[], None]:
    """One control step of bare physics (``solver.step`` x decimation) on the env's model.

    Uses the env's states and control as they are (joint targets fixed at what the last
    env step wrote), captured as one Warp graph when the env captures its own step.
    The env's ``state_0`` / ``state_1`` attributes are not swapped.
    """
    import warp as wp

    solver, control, dt = env.solver, env.control, env.physics_dt
    s0, s1 = env.state_0, env.state_1

    def body() -> None:
        a, b = s0, s1
        for _ in range(env.decimation):
            solver.step(a, b, control, None, dt)
            a, b = b, a

    if not env._capture:
        return body
    with wp.ScopedDevice(env.device), wp.ScopedCapture() as capture:
        body()
    graph = capture.graph

    def replay() -> None:
        wp.capture_launch(graph)

    return replay


def _solver_iterations(env) -> tuple[float, float]:
    """Mean and max over worlds of MuJoCo's iteration count at the last substep (host read)."""
    if env.backend == "mujoco_c":
        # MuJoCo C solves each constraint island on its own: a world's count is its largest
        n = np.array([d.solver_niter[: max(d.nisland, 1)].max() for d in env.solver.mj_datas],
                     dtype=np.float64)  # fmt: skip
        return float(n.mean()), float(n.max())
    niter = getattr(getattr(env.solver, "mjw_data", None), "solver_niter", None)
    if niter is None:
        return float("nan"), float("nan")
    n = niter.numpy()
    return float(n.mean()), float(n.max())


def _solver_load(env, step: Callable[[], None], steps: int, cap: int) -> dict[str, float]:
    """``steps`` more steps, each followed by a host read of the slowest world's count."""
    slowest = []
    for _ in range(steps):
        step()
        slowest.append(_solver_iterations(env)[1])
    top = np.asarray(slowest, dtype=np.float64)
    return {"cap": float(cap), "slowest_mean": float(top.mean()),
            "capped_fraction": float((top >= cap).mean())}  # fmt: skip


def _hold_actions(env):
    import torch

    a = torch.zeros(env.num_worlds, env.num_actions, device=env.actions.device)
    a[:, 12:] = 1.0  # magnets on, joints at the nominal pose
    return a


def fresh_policy(env):
    """A freshly initialised ConcurrentPolicy with the default (paper) network sizes."""
    import torch

    from magwarp.rl import ConcurrentPolicy
    from magwarp.train import PPOSettings

    cfg = PPOSettings().to_ppo_config()
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(0)
        pol = ConcurrentPolicy(
            int(env.obs.shape[-1]), int(env.privileged.shape[-1]), int(env.estimator_offset),
            env.num_actions, cfg.actor_hidden, cfg.critic_hidden, cfg.estimator_hidden,
            cfg.init_std, cfg.magnet_init_std, cfg.magnet_mean_init,
        )  # fmt: skip
    return pol.to(env.actions.device).eval()


def trained_policy(path: str):
    """A :class:`~magwarp.evaluation.runner.PolicyController` for a checkpoint or ``pretrained``."""
    from magwarp.evaluation.runner import make_controller

    return make_controller(None, path)


def sync_check(env, step: Callable[[], None], spin_s: float = 0.2) -> dict[str, Any]:
    """Look for host synchronisation inside one call of ``step`` (CUDA only).

    Three checks:

    - ``graph``: the env's step graph for the mode used is in ``env._graphs`` (the step
      replayed a captured graph; a host sync inside the captured part would have made
      the capture fail, so that part is sync-free by construction);
    - ``torch_sync_warnings``: warnings raised under ``torch.cuda.set_sync_debug_mode``
      ("warn") during one step; this sees synchronising *torch* calls only (``.item()``,
      ``.cpu()``, ``nonzero``, blocking copies), not Warp's (``.numpy()``,
      ``wp.synchronize*``) nor raw CUDA calls from Newton or MuJoCo Warp;
    - ``host_blocked``: a spin kernel of ``spin_s`` seconds is queued on both the torch
      and the Warp stream, then one step is issued; if the step returns to the host
      before the spin would have finished, nothing in it waited for the GPU. This sees
      every blocking sync on those streams (torch, Warp, driver), but not work that
      merely runs slowly on the host, nor syncs on other streams.
    """
    import torch
    import warp as wp

    report: dict[str, Any] = {
        "graph": bool(env._graphs),
        "graph_keys": [list(k) for k in env._graphs],
    }
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        torch.cuda.set_sync_debug_mode("warn")
        try:
            step()
        finally:
            torch.cuda.set_sync_debug_mode("default")
    report["torch_sync_warnings"] = sum("synchroniz" in str(w.message).lower() for w in caught)
    _sync(env.device)

    # calibrate torch.cuda._sleep: cycles per second on this card
    cycles = 10_000_000
    start, end = torch.cuda.Event(enable_timing=True), torch.cuda.Event(enable_timing=True)
    start.record()
    torch.cuda._sleep(cycles)
    end.record()
    torch.cuda.synchronize()
    per_s = cycles / max(start.elapsed_time(end) / 1e3, 1e-9)
    spin = int(per_s * spin_s)
    warp_stream = torch.cuda.ExternalStream(wp.get_stream(env.device).cuda_stream)
    torch.cuda._sleep(spin)
    with torch.cuda.stream(warp_stream):
        torch.cuda._sleep(spin)
    t0 = time.perf_counter()
    step()
    host_s = time.perf_counter() - t0
    _sync(env.device)
    report["spin_ms"] = spin_s * 1e3
    report["host_step_ms"] = host_s * 1e3
    report["host_blocked"] = host_s > 0.5 * spin_s
    return report


def bench_worlds(
    worlds: int,
    device: str = "cpu",
    steps: int = 40,
    warmup: int = 3,
    theta_deg: float = 0.0,
    seed: int = 0,
    overrides: Sequence[str] = (),
    explore: bool = False,
    policy: str | None = None,
) -> BenchResult:
    """Build one env of ``worlds`` worlds and time (a) physics, (b) env, (c) env + policy.

    ``explore``: (c) samples actions from the policy's Gaussian (the load of training
    collection: flailing legs, magnets switching, falls and resets) instead of its mean.
    ``policy``: a checkpoint path or ``pretrained`` for (c), built in its training env
    (``overrides`` still apply on top); None: a fresh policy in the default env with
    standing commands.
    """
    import dataclasses

    import torch

    from magwarp.config import CommandSettings, EnvConfig, apply_overrides
    from magwarp.env import ClimbEnv

    controller = trained_policy(policy) if policy is not None else None
    if controller is not None:
        cfg = dataclasses.replace(
            controller.base_env_config(), num_worlds=worlds, device=device, seed=seed,
            theta_deg=theta_deg, p_attach=1.0,
        )  # fmt: skip
    else:
        cfg = EnvConfig(
            num_worlds=worlds, device=device, seed=seed, theta_deg=theta_deg, p_attach=1.0,
            commands=CommandSettings(standing_fraction=1.0),
        )  # fmt: skip
    cfg = apply_overrides(cfg, list(overrides))
    t0 = time.perf_counter()
    env = ClimbEnv(cfg)
    build_s = time.perf_counter() - t0
    actions = _hold_actions(env)
    env.step(actions)  # writes the fixed joint targets into env.control

    physics = physics_step_fn(env)
    for _ in range(warmup):
        physics()
    t_phys = _timed(physics, steps, env.device)
    niter = {"physics": _solver_iterations(env)}

    env.reset()
    env_step = lambda: env.step(actions)  # noqa: E731
    for _ in range(warmup):
        env_step()
    t_env = _timed(env_step, steps, env.device)
    niter["env"] = _solver_iterations(env)

    env.reset()
    if controller is not None:
        controller.bind(env)
        net = controller.policy
    else:
        net = fresh_policy(env)

    def policy_step() -> None:
        with torch.inference_mode():
            if explore:
                out = net.act(env.obs, env.privileged)
                act, contact = out.actions, out.contact_prob
            else:
                act, contact = net.act_inference(env.obs)
            env.step(act, contact_prob=contact)

    # --explore's draws from the seed, apart from the caller's random state
    devices = [] if env.device == "cpu" else [torch.device(env.device)]
    with torch.random.fork_rng(devices=devices):
        torch.manual_seed(seed)
        for _ in range(warmup):
            policy_step()
        t_pol = _timed(policy_step, steps, env.device)
        niter["env_policy"] = _solver_iterations(env)
        load = _solver_load(env, policy_step, steps, cfg.sim.solver_iterations)

    def inference() -> None:
        with torch.inference_mode():
            net.act_inference(env.obs)

    inference()
    t_inf = _timed(inference, steps, env.device)

    sync = sync_check(env, policy_step) if env.device.startswith("cuda") else None
    n = steps * env.num_worlds
    phys, envr, polr = n / t_phys, n / t_env, n / t_pol
    return BenchResult(
        worlds=worlds, physics_steps_per_s=phys, env_steps_per_s=envr,
        env_policy_steps_per_s=polr, ratio=envr / phys,
        physics_substeps_per_s=phys * env.decimation, policy_ms_per_step=t_inf / steps * 1e3,
        steps=steps, build_s=build_s, solver_iterations={k: v[0] for k, v in niter.items()},
        solver_iterations_max={k: v[1] for k, v in niter.items()}, solver_load=load,
        policy=policy, sync=sync,
    )  # fmt: skip


def run_bench(
    device: str,
    worlds: Sequence[int],
    steps: int | None = None,
    warmup: int = 3,
    theta_deg: float = 0.0,
    seed: int = 0,
    overrides: Sequence[str] = (),
    on_result: Callable[[BenchResult], None] | None = None,
    explore: bool = False,
    policy: str | None = None,
) -> dict[str, Any]:
    """Benchmark every world count; the JSON document ``magwarp bench --json`` writes.

    ``steps`` None: 200 timed control steps per loop on CUDA, 40 on CPU.
    """
    import warp as wp

    from magwarp.env import resolve_device

    with contextlib.suppress(AttributeError):  # no banner or module-load lines
        wp.config.log_level = wp.LOG_WARNING
    wp.config.quiet = True
    if steps is not None and steps < 1:
        raise ConfigError(f"--steps must be >= 1, got {steps}")
    if warmup < 1:
        raise ConfigError(f"--warmup must be >= 1 got {warmup}")
    for n in worlds:
        if n < 1:
            raise ConfigError(f"--worlds must be >= 1, got {n}")
    dev = resolve_device(device)
    if policy is not None:
        trained_policy(policy)  # a missing or foreign checkpoint fails before the long run
    if steps is None:
        steps = 200 if dev.startswith("cuda") else 40
    results = []
    for n in worlds:
        r = bench_worlds(n, dev, steps, warmup, theta_deg, seed, overrides, explore, policy)
        results.append(r)
        if on_result is not None:
            on_result(r)
    return {
        "device": dev,
        "card": card_name(dev),
        "theta_deg": theta_deg,
        "explore": explore,
        "policy": policy,
        "set": list(overrides),
        "steps": steps,
        "results": [_result_json(r) for r in results],
    }


def _result_json(r: BenchResult) -> dict[str, Any]:
    d = asdict(r)
    if d["sync"] is None:
        del d["sync"]
    return d


def write_json(path: Path, doc: dict[str, Any]) -> None:
    try:
        path.write_text(json.dumps(doc, indent=2) + "\n")
    except OSError as e:
        raise BenchOutputError(f"cannot write --json {path}: {e.strerror or e}") from None


__all__ = [
    "BenchOutputError",
    "BenchResult",
    "bench_worlds",
    "card_name",
    "check_json_path",
    "fresh_policy",
    "parse_worlds",
    "physics_step_fn",
    "run_bench",
    "sync_check",
    "trained_policy",
    "write_json",
]
