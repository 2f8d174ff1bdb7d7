"""Running mean / variance normalization of observation vectors (Chan's parallel merge).

Statistics are kept in float64 on the normalizer's device and merged batch by batch with
Chan et al.'s pairwise formula, which needs no host-side branch: a first batch merged into
the empty state (count 0) simply becomes the state. ``forward`` uses float32 copies of the
mean and standard deviation, refreshed after every merge, so a step costs two small
kernels and no host synchronisation.

Data-parallel training sets ``all_reduce`` (an in-place sum over the ranks): ``update``
then merges the moments of every rank's batch, so all ranks keep the same statistics,
those of one process that saw the concatenated batch (docs/distributed.md).
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import nn

VAR_EPS = 1e-6
"""Added to the variance before the square root: a constant channel divides by 1e-3."""


class EmpiricalNormalizer(nn.Module):
    """y = clip((x - mean) / sqrt(var + 1e-6), -clip, +clip), statistics of every x seen.

    Args:
        size: length of the vectors (last dimension of x).
        clip: clip bound in standard deviations (5.0 by default).
        frozen: if True, ``update`` is a no-op (evaluation / fine-tuning).
    """

    def __init__(self, size: int, clip: float = 5.0, frozen: bool = False):
        super().__init__()
        self.size = int(size)
        self.clip = float(clip)
        self.frozen = bool(frozen)
        self.register_buffer("count", torch.zeros((), dtype=torch.float64))
        self.register_buffer("mean", torch.zeros(size, dtype=torch.float64))
        self.register_buffer("var", torch.ones(size, dtype=torch.float64))
        self.register_buffer("_mean32", torch.zeros(size), persistent=False)
        self.register_buffer("_std32", torch.ones(size), persistent=False)
        self._refresh()
        self.all_reduce: Callable[[torch.Tensor], object] | None = None
        """In-place sum over the ranks of data-parallel training (None: one process)."""

    @property
    def std(self) -> torch.Tensor:
        return torch.sqrt(self.var + VAR_EPS)

    def _refresh(self) -> None:
        self._mean32.copy_(self.mean)
        self._std32.copy_(self.std)

    @torch.no_grad()
    def merge(self, count: torch.Tensor | float, mean: torch.Tensor, var: torch.Tensor) -> None:
        """Merge external statistics (population variance ``var`` of ``count`` samples).

        This is the hook for multi-GPU training: all-gather (count, mean, var) of every
        rank and merge them. It ignores ``frozen``.
        """
        # A Python count stays a Python number: no host-to-device copy in the step loop.
        n_b = count.to(self.mean.device, torch.float64) if torch.is_tensor(count) else count
        mean_b = mean.to(device=self.mean.device, dtype=torch.float64)
        var_b = var.to(device=self.mean.device, dtype=torch.float64)
        n_a = self.count.clone()
        n = n_a + n_b
        delta = mean_b - self.mean
        frac_b = n_b / n
        m2 = self.var * n_a + var_b * n_b + delta * delta * n_a * frac_b
        self.mean.add_(delta * frac_b)
        self.var.copy_(m2 / n)
        self.count.copy_(n)
        self._refresh()

    @torch.no_grad()
    def update(self, x: torch.Tensor) -> None:
        """Merge the statistics of the batch ``x`` (..., size); no-op when frozen."""
        if self.frozen:
            return
        x = x.reshape(-1, self.size)
        var_b, mean_b = torch.var_mean(x.to(torch.float64), dim=0, correction=0)
        if self.all_reduce is None:
            self.merge(float(x.shape[0]), mean_b, var_b)
        else:
            self._merge_all_ranks(float(x.shape[0]), mean_b, var_b)

    def _merge_all_ranks(self, n_b: float, mean_b: torch.Tensor, var_b: torch.Tensor) -> None:
        # Moments about the running mean (equal on every rank), so the float64 sums do
        # not cancel once the statistics have settled: one all-reduce of 2 * size + 1.
        d = mean_b - self.mean
        buf = torch.cat([
            torch.full((1,), n_b, dtype=torch.float64, device=self.mean.device),
            d * n_b, (var_b + d * d) * n_b,
        ])  # fmt: skip
        self.all_reduce(buf)
        n = buf[0]
        d_all = buf[1 : 1 + self.size] / n
        var_all = (buf[1 + self.size :] / n - d_all * d_all).clamp_min(0.0)
        self.merge(n, self.mean + d_all, var_all)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = (x - self._mean32) / self._std32
        return torch.clamp(y, -self.clip, self.clip)

    def stats(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(count, mean, var) for exchanging statistics between ranks."""
        return self.count.clone(), self.mean.clone(), self.var.clone()

    def _load_from_state_dict(self, *args, **kwargs):
        super()._load_from_state_dict(*args, **kwargs)
        self._refresh()
