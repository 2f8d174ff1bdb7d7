"""Learner checkpoints: atomic save, ``weights_only`` load, restore into a runner.

A checkpoint is one ``torch.save`` dict of plain tensors / dicts / lists / str / int /
float / bool / None, so ``torch.load(path, weights_only=True)`` reads it (see
docs/learning.md for the keys).
"""

from __future__ import annotations

import contextlib
import os
import tempfile
import warnings
from pathlib import Path
from typing import Any

import torch

from magwarp.errors import MagwarpError
from magwarp.rl.ppo import PPOConfig

FORMAT = "magwarp-rl-checkpoint"
VERSION = 1
REQUIRED_KEYS = (
    "format", "version", "iteration", "total_steps", "dims", "ppo_config", "actor_critic",
    "estimator", "obs_normalizer", "privileged_normalizer", "optimizer", "estimator_optimizer",
    "learning_rate", "rng", "extra",
)  # fmt: skip


class CheckpointError(MagwarpError):
    """A checkpoint that is missing, unreadable, corrupt or does not fit the learner."""


def _one_line(text: str, limit: int = 200) -> str:
    first = str(text).strip().splitlines()[0] if str(text).strip() else ""
    return first if len(first) <= limit else first[: limit - 3] + "..."


def _check_plain(value: Any, where: str) -> None:
    if value is None or isinstance(value, bool | int | float | str | torch.Tensor):
        return
    if isinstance(value, dict):
        for k, v in value.items():
            if not isinstance(k, str | int):
                raise CheckpointError(f"{where}: key {k!r} is not a str or int")
            _check_plain(v, f"{where}.{k}")
        return
    if isinstance(value, list | tuple):
        for i, v in enumerate(value):
            _check_plain(v, f"{where}[{i}]")
        return
    raise CheckpointError(
        f"{where}: {type(value).__name__} cannot be stored (use tensors, dicts, lists, "
        "str, int, float, bool or None)"
    )


def _rng_state(runner) -> dict[str, Any]:
    state: dict[str, Any] = {
        "torch_cpu": torch.get_rng_state(),
        "action_generator": runner.action_generator.get_state(),
        "shuffle_generator": runner.shuffle_generator.get_state(),
    }
    if torch.cuda.is_available():
        state["torch_cuda"] = list(torch.cuda.get_rng_state_all())
    return state


def _dims(runner) -> dict[str, int]:
    pol = runner.policy
    return {
        "obs": pol.obs_dim,
        "privileged": pol.privileged_dim,
        "actions": runner.num_actions,
        "estimator_offset": pol.estimator_offset,
    }


def checkpoint_dict(runner, extra: dict | None = None) -> dict[str, Any]:
    """The checkpoint of ``runner`` as a dict (what ``save_checkpoint`` writes)."""
    pol, alg = runner.policy, runner.alg
    extra = dict(extra or {})
    _check_plain(extra, "extra")
    return {
        "format": FORMAT,
        "version": VERSION,
        "iteration": int(runner.iteration),
        "total_steps": int(runner.total_steps),
        "dims": _dims(runner),
        "ppo_config": runner.cfg.to_dict(),
        "actor_critic": pol.actor_critic.state_dict(),
        "estimator": pol.estimator.state_dict(),
        "obs_normalizer": pol.obs_normalizer.state_dict(),
        "privileged_normalizer": pol.privileged_normalizer.state_dict(),
        "optimizer": alg.optimizer.state_dict(),
        "estimator_optimizer": alg.estimator_optimizer.state_dict(),
        "learning_rate": float(alg.learning_rate),
        "rng": _rng_state(runner),
        "extra": extra,
    }


def save_checkpoint(path: str | os.PathLike, runner, extra: dict | None = None) -> Path:
    """Write ``runner``'s learner state (and ``extra``) to ``path`` atomically.

    The dict goes to a temporary file in the same directory, is fsync'ed and renamed over
    ``path`` (``os.replace``), then the directory is fsync'ed: a crash leaves either the
    old file or the new one, never a partial file. ``extra`` must be plain data.
    """
    return save_checkpoint_data(path, checkpoint_dict(runner, extra))


def save_checkpoint_data(path: str | os.PathLike, data: dict[str, Any]) -> Path:
    """Write a checkpoint dict (``checkpoint_dict``'s shape) to ``path`` atomically."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            torch.save(data, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    with contextlib.suppress(OSError):  # not every platform can fsync a directory
        dfd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)
    return path


def load_checkpoint(
    path: str | os.PathLike, map_location: str | torch.device | None = "cpu"
) -> dict[str, Any]:
    """Read a checkpoint with ``weights_only=True``; CheckpointError if it is not usable."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint not found: {path}")
    try:
        data = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as e:  # torch raises many types for a damaged file
        raise CheckpointError(
            f"cannot read checkpoint {path}: corrupt or not a torch file "
            f"({type(e).__name__}: {_one_line(e)})"
        ) from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise CheckpointError(f"{path} is not a magwarp learner checkpoint")
    if data.get("version") != VERSION:
        raise CheckpointError(
            f"{path}: checkpoint version {data.get('version')!r}, this magwarp reads {VERSION}"
        )
    missing = [k for k in REQUIRED_KEYS if k not in data]
    if missing:
        raise CheckpointError(f"{path}: checkpoint lacks {', '.join(missing)}")
    return data


def check_layout_hash(ckpt: dict[str, Any], expected: str, key: str = "obs_layout_hash") -> None:
    """Raise CheckpointError unless ``ckpt['extra'][key] == expected``."""
    found = ckpt.get("extra", {}).get(key)
    if found is None:
        raise CheckpointError(f"checkpoint has no {key}; cannot check the observation layout")
    if str(found) != str(expected):
        raise CheckpointError(
            f"observation layout mismatch: checkpoint {key} {found}, current {expected} "
            "(the env's observation/history settings differ from the ones trained with)"
        )


def widen_privileged(ckpt: dict[str, Any], runner) -> dict[str, Any]:
    """A copy of ``ckpt`` whose critic takes ``runner``'s longer privileged state.

    The new entries are the last ones: they get zero input weights in the critic's first
    layer (so every value is unchanged until training moves them), normalizer mean 0 and
    variance 1, and zero Adam moments. A checkpoint that already fits is returned as is.
    """
    pol = runner.policy
    old, new = int(ckpt["dims"]["privileged"]), int(pol.privileged_dim)
    if old == new:
        return ckpt
    if old > new:
        raise CheckpointError(
            f"checkpoint privileged state has {old} entries, this env {new}: it cannot shrink"
        )
    extra = new - old
    name = "critic.0.weight"
    ac = dict(ckpt["actor_critic"])
    weight = ac[name]
    ac[name] = torch.cat([weight, weight.new_zeros(weight.shape[0], extra)], dim=1)
    norm = dict(ckpt["privileged_normalizer"])
    norm["mean"] = torch.cat([norm["mean"], norm["mean"].new_zeros(extra)])
    norm["var"] = torch.cat([norm["var"], norm["var"].new_ones(extra)])
    optim = {**ckpt["optimizer"], "state": dict(ckpt["optimizer"]["state"])}
    index = [n for n, _ in pol.actor_critic.named_parameters()].index(name)
    if index in optim["state"]:
        moments = dict(optim["state"][index])
        for key in ("exp_avg", "exp_avg_sq"):
            m = moments[key]
            moments[key] = torch.cat([m, m.new_zeros(m.shape[0], extra)], dim=1)
        optim["state"][index] = moments
    dims = {**ckpt["dims"], "privileged": new}
    return {**ckpt, "actor_critic": ac, "privileged_normalizer": norm, "optimizer": optim,
            "dims": dims}  # fmt: skip


def restore(
    runner, ckpt: dict[str, Any], *, optimizer: bool = True, rng: bool = True
) -> dict[str, Any]:
    """Load ``ckpt`` into ``runner`` (networks, normalizers, optimizers, LR, iteration, RNG).

    ``optimizer=False`` keeps fresh optimizers (fine-tuning); ``rng=False`` keeps the
    runner's generators. The env is reset at the next ``learn``. Returns ``ckpt['extra']``.
    """
    pol, alg = runner.policy, runner.alg
    want = _dims(runner)
    for k, v in want.items():
        if int(ckpt["dims"].get(k, -1)) != v:
            raise CheckpointError(
                f"checkpoint does not fit this env: {k} is {ckpt['dims'].get(k)} there, {v} here"
            )
    saved = ckpt["ppo_config"]
    for k in ("actor_hidden", "critic_hidden", "estimator_hidden"):
        if tuple(saved.get(k, ())) != tuple(getattr(runner.cfg, k)):
            raise CheckpointError(
                f"checkpoint network {k} {list(saved.get(k, ()))} differs from the "
                f"configured {list(getattr(runner.cfg, k))}"
            )
    try:
        pol.actor_critic.load_state_dict(ckpt["actor_critic"])
        pol.estimator.load_state_dict(ckpt["estimator"])
        pol.obs_normalizer.load_state_dict(ckpt["obs_normalizer"])
        pol.privileged_normalizer.load_state_dict(ckpt["privileged_normalizer"])
        if optimizer:
            alg.optimizer.load_state_dict(ckpt["optimizer"])
            alg.estimator_optimizer.load_state_dict(ckpt["estimator_optimizer"])
    except (RuntimeError, KeyError, ValueError) as e:
        raise CheckpointError(f"checkpoint does not fit the learner: {_one_line(e)}") from None
    if optimizer:
        alg.set_learning_rate(float(ckpt["learning_rate"]))
    if rng:
        r = ckpt["rng"]
        torch.set_rng_state(r["torch_cpu"].cpu())
        runner.shuffle_generator.set_state(r["shuffle_generator"].cpu())
        try:
            runner.action_generator.set_state(r["action_generator"].cpu())
        except RuntimeError:  # saved on another device type: its state does not transfer
            warnings.warn(
                "checkpoint action-noise RNG is from another device type; keeping the "
                "runner's seeded generator (the run is not bit-identical to the original)",
                stacklevel=2,
            )
        cuda = r.get("torch_cuda")
        if cuda and torch.cuda.is_available() and len(cuda) == torch.cuda.device_count():
            torch.cuda.set_rng_state_all([s.cpu() for s in cuda])
    runner.iteration = int(ckpt["iteration"])
    runner.total_steps = int(ckpt["total_steps"])
    runner.request_reset()
    return ckpt["extra"]


def config_from_checkpoint(ckpt: dict[str, Any]) -> PPOConfig:
    """The PPOConfig the checkpoint was trained with."""
    try:
        return PPOConfig.from_dict(dict(ckpt["ppo_config"]))
    except (TypeError, ValueError) as e:
        raise CheckpointError(f"checkpoint ppo_config is not usable: {_one_line(e)}") from None


# the learned parts a weight average takes the mean of (the normalizers' count stays the last's)
_AVERAGED = {
    "actor_critic": None,
    "estimator": None,
    "obs_normalizer": ("mean", "var"),
    "privileged_normalizer": ("mean", "var"),
}


def average_checkpoints(ckpts: list[dict[str, Any]]) -> dict[str, Any]:
    """The uniform weight average of checkpoints of one run (stochastic weight averaging).

    Along one run at a small learning rate, the policy drifts from checkpoint to checkpoint
    about a common point; the mean of the networks' weights (actor, critic, action std,
    estimator) and of the normalizers' statistics sits nearer that point than any one of
    them. Everything else (optimizer state, RNG, iteration, config) is the latest
    checkpoint's, and ``extra['averaged_from']`` lists the averaged iterations. The
    checkpoints must share the config hash and every tensor's shape: CheckpointError if not.
    """
    if not ckpts:
        raise CheckpointError("nothing to average: no checkpoints given")
    ckpts = sorted(ckpts, key=lambda c: int(c["iteration"]))
    last = ckpts[-1]
    hashes = {c["extra"].get("config_hash") for c in ckpts}
    if len(hashes) != 1:
        raise CheckpointError(
            "checkpoints of different runs (config hashes " + ", ".join(map(str, hashes)) + ")"
        )
    iterations = [int(c["iteration"]) for c in ckpts]
    if len(set(iterations)) != len(iterations):
        raise CheckpointError(f"the same iteration given twice: {iterations}")
    out = dict(last)
    for part, fields in _AVERAGED.items():
        merged = dict(last[part])
        for name in fields or merged:
            values = [c[part].get(name) for c in ckpts]
            ref = values[-1]
            if not isinstance(ref, torch.Tensor) or not ref.is_floating_point():
                continue
            if any(not isinstance(v, torch.Tensor) or v.shape != ref.shape for v in values):
                raise CheckpointError(f"{part}.{name}: shapes differ between the checkpoints")
            merged[name] = torch.stack([v.to(torch.float64) for v in values]).mean(0).to(ref.dtype)
        out[part] = merged
    out["extra"] = {**last["extra"], "averaged_from": iterations}
    return out
