"""Data-parallel training over ``torch.distributed``: one env and one learner per rank.

``torchrun --nproc_per_node=K -m magwarp.cli train --distributed ...`` starts K processes;
:func:`init_distributed` joins them (gloo on the CPU, NCCL on CUDA, rank r on
``cuda:LOCAL_RANK``) and returns a :class:`Communicator`, which the runner and PPO use
for the few collectives of a data-parallel update:

* weights broadcast from rank 0 when the runner is built (and after a restore);
* gradients averaged after every backward (one flattened all-reduce per mini-batch);
* one small all-reduce per mini-batch of the KL (so the adaptive learning rate is the
  same everywhere), the estimator's sample count and, in ``minibatch`` mode, the
  advantage moments; once per rollout the advantage moments in ``rollout`` mode;
* the observation normalizers' batch moments, every env step (two tiny all-reduces);
* the iteration's statistics and the stop decision, once per iteration.

Every rank must make the same calls in the same order; see docs/distributed.md.
"""

from __future__ import annotations

import datetime
import os
from collections.abc import Callable, Iterable
from typing import Any, TypeVar

import torch
import torch.distributed as dist
from torch import nn

from magwarp.errors import ConfigError, MagwarpError

RANK_SEED_STRIDE = 10007
"""Rank r uses seed + 10007 r (env and learner): far from the learner's own seed + 1."""

LAUNCH_VARS = ("RANK", "WORLD_SIZE", "LOCAL_RANK", "MASTER_ADDR", "MASTER_PORT")

T = TypeVar("T")


class DistributedError(ConfigError):
    """``--distributed`` without a launcher, or with a device the ranks cannot share."""


def rank_seed(seed: int, rank: int) -> int:
    """The seed rank ``rank`` uses for ``seed`` (rank 0 keeps it)."""
    return int(seed) + RANK_SEED_STRIDE * int(rank)


def backend_for(device: str) -> str:
    """gloo for ``cpu``, nccl for ``cuda`` (DistributedError for anything else)."""
    if device == "cpu":
        return "gloo"
    if device == "cuda":
        return "nccl"
    raise DistributedError(
        f"--distributed takes --device cpu or cuda, got {device!r} "
        "(rank r uses cuda:LOCAL_RANK; pick GPUs with CUDA_VISIBLE_DEVICES)"
    )


def launch_info(environ: dict[str, str] | None = None) -> tuple[int, int, int]:
    """(rank, world size, local rank) from the launcher's variables (torchrun sets them)."""
    environ = os.environ if environ is None else environ
    missing = [k for k in LAUNCH_VARS if not environ.get(k)]
    if missing:
        raise DistributedError(
            f"--distributed: {', '.join(missing)} not set; launch with torchrun "
            "--nproc_per_node=K -m magwarp.cli train --distributed ..."
        )
    try:
        rank, size, local = (int(environ[k]) for k in ("RANK", "WORLD_SIZE", "LOCAL_RANK"))
    except ValueError:
        raise DistributedError(
            "--distributed: RANK, WORLD_SIZE, LOCAL_RANK must be integers"
        ) from None
    if not 0 <= rank < size or local < 0:
        raise DistributedError(f"--distributed: rank {rank} of world size {size} is invalid")
    return rank, size, local


class Communicator:
    """Collectives over the default process group, on the tensors' device.

    Attributes: ``rank``, ``world_size``, ``local_rank``, ``backend``, ``device`` (the
    torch device of this rank's env and learner), ``env_device`` (its Warp name).
    """

    def __init__(self, rank: int, world_size: int, local_rank: int, backend: str, device: str):
        self.rank, self.world_size, self.local_rank = int(rank), int(world_size), int(local_rank)
        self.backend = backend
        self.env_device = device
        self.device = torch.device(device)

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    # ------------------------------------------------------------------ tensors

    def all_reduce_sum_(self, t: torch.Tensor) -> torch.Tensor:
        """Sum ``t`` over the ranks, in place (no host synchronisation on NCCL)."""
        dist.all_reduce(t, op=dist.ReduceOp.SUM)
        return t

    def average_gradients(self, params: Iterable[nn.Parameter]) -> None:
        """Replace every ``.grad`` by its mean over the ranks (one flattened all-reduce).

        A parameter without a gradient contributes zeros and gets the average, so every
        rank ends with the same set of gradients.
        """
        params = list(params)
        flat = torch.cat([
            p.grad.reshape(-1) if p.grad is not None else torch.zeros(p.numel(), device=p.device)
            for p in params
        ])  # fmt: skip
        dist.all_reduce(flat, op=dist.ReduceOp.SUM)
        flat.div_(self.world_size)
        offset = 0
        for p in params:
            g = flat[offset : offset + p.numel()].view_as(p)
            if p.grad is None:
                p.grad = g.clone()
            else:
                p.grad.copy_(g)
            offset += p.numel()

    @torch.no_grad()
    def broadcast_module_(self, module: nn.Module, src: int = 0) -> None:
        """Copy every parameter and buffer (persistent or not) of rank ``src`` to all ranks."""
        for t in [*module.parameters(), *module.buffers()]:
            dist.broadcast(t.data, src=src)

    def broadcast_float(self, value: float, src: int = 0) -> float:
        """Rank ``src``'s ``value`` on every rank."""
        t = torch.tensor([float(value)], dtype=torch.float64, device=self.device)
        dist.broadcast(t, src=src)
        return float(t.item())

    def any(self, flag: bool) -> bool:
        """True on every rank if ``flag`` is True on any (one tiny all-reduce)."""
        t = torch.tensor([1.0 if flag else 0.0], device=self.device)
        dist.all_reduce(t, op=dist.ReduceOp.MAX)
        return bool(t.item() > 0)

    def mean_std(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Mean and unbiased std of ``x`` over all ranks' elements (float64 sums)."""
        x64 = x.detach().reshape(-1).to(torch.float64)
        s = torch.stack([torch.tensor(float(x64.numel()), dtype=torch.float64,
                                      device=x.device), x64.sum(), x64.square().sum()])  # fmt: skip
        self.all_reduce_sum_(s)
        return mean_std_from_sums(s[0], s[1], s[2], x.dtype)

    # ------------------------------------------------------------------ objects

    def broadcast_object(self, obj: Any = None, src: int = 0) -> Any:
        """Rank ``src``'s ``obj`` on every rank (pickled)."""
        box = [obj]
        dist.broadcast_object_list(box, src=src)
        return box[0]

    def run_on_main(self, fn: Callable[[], T]) -> T:
        """Run ``fn`` on rank 0; every rank returns its result or raises its MagwarpError.

        So that an error on rank 0 (an output folder that cannot be written) stops every
        rank with the same message instead of leaving them waiting in a collective.
        """
        result, error = None, None
        if self.is_main:
            try:
                result = fn()
            except MagwarpError as e:
                error = e
        result, error = self.broadcast_object((result, error))
        if error is not None:
            raise error
        return result

    def barrier(self) -> None:
        dist.barrier()

    def close(self) -> None:
        if dist.is_initialized():
            dist.destroy_process_group()


def mean_std_from_sums(
    n: torch.Tensor, s1: torch.Tensor, s2: torch.Tensor, dtype: torch.dtype = torch.float32
) -> tuple[torch.Tensor, torch.Tensor]:
    """Mean and unbiased std from (count, sum, sum of squares), as ``Tensor.std`` defines it."""
    mean = s1 / n
    var = ((s2 - n * mean * mean) / (n - 1.0).clamp_min(1.0)).clamp_min(0.0)
    return mean.to(dtype), var.sqrt().to(dtype)


def init_distributed(device: str, timeout_s: float = 1800.0) -> Communicator:
    """Join the process group torchrun set up; the Communicator of this rank.

    ``device`` is the configured one (``cpu`` or ``cuda``); rank r's env and learner use
    ``cuda:LOCAL_RANK`` (NCCL) or the CPU (gloo). DistributedError (one CLI line) without
    the launcher's variables, with ``cuda:N``, or with fewer visible GPUs than local ranks.
    """
    backend = backend_for(device)
    rank, size, local = launch_info()
    if backend == "nccl":
        n = torch.cuda.device_count() if torch.cuda.is_available() else 0
        if n == 0:
            raise DistributedError("--distributed --device cuda, but torch sees no CUDA GPU here")
        if local >= n:
            raise DistributedError(
                f"local rank {local} needs GPU cuda:{local}, but only {n} are visible "
                "(--nproc_per_node must not exceed the GPUs per node)"
            )
        torch.cuda.set_device(local)
        rank_device = f"cuda:{local}"
    else:
        rank_device = "cpu"
    if not dist.is_initialized():
        kwargs: dict[str, Any] = {}
        if backend == "nccl":
            kwargs["device_id"] = torch.device(rank_device)
        dist.init_process_group(
            backend, init_method="env://", rank=rank, world_size=size,
            timeout=datetime.timedelta(seconds=timeout_s), **kwargs,
        )  # fmt: skip
    return Communicator(rank, size, local, backend, rank_device)


__all__ = [
    "RANK_SEED_STRIDE",
    "Communicator",
    "DistributedError",
    "backend_for",
    "init_distributed",
    "launch_info",
    "mean_std_from_sums",
    "rank_seed",
]
