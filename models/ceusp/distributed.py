"""Data-parallel training: ``torchrun --nproc-per-node N -m ceusp.train ...``.

A run on N processes computes what one process computes on the same global batch:

* every rank draws the same DSS plan, builds and augments the same global batch (same
  seeds) and keeps its own contiguous slice of the batch's locations, so the ranks see
  disjoint parts of one plan and the global batch is the single-process one;
* BatchNorm in training mode uses the statistics of the global batch
  (:class:`GlobalBatchNorm`; ``nn.SyncBatchNorm`` refuses CPU tensors, and gloo is CPU);
* the batch-hard triplet loss mines over the gathered global batch (:func:`gather`);
  CE and KL are per-rank means, and DDP's gradient average makes them global means;
* FSS descriptors are computed on rank 0 and the neighbour table is broadcast;
* rank 0 alone evaluates, logs and writes checkpoints, which hold the bare model's
  state (no ``module.`` prefix, no world size), so a run resumes on any number of ranks
  whose count divides the batch.

Through the autograd collectives (``torch.distributed.nn``) every rank's loss contains
the global triplet and BN terms; their backward sums over ranks, and DDP's average over
ranks then gives exactly the single-process gradient.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any

import torch
import torch.distributed as dist
import torch.distributed.nn.functional as dist_nn
from torch import nn


@dataclass
class Context:
    """This process's place in the run (rank 0 of 1 without torchrun)."""

    rank: int = 0
    world: int = 1
    device: torch.device = torch.device("cpu")

    @property
    def main(self) -> bool:
        return self.rank == 0

    @property
    def distributed(self) -> bool:
        return self.world > 1


def init(device: str = "cpu") -> Context:
    """Join the process group torchrun describes (gloo on CPU, nccl on CUDA), if there is one."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if device == "cuda":
        local = int(os.environ.get("LOCAL_RANK", "0"))
        torch.cuda.set_device(local)
        target = torch.device("cuda", local)
    else:
        target = torch.device("cpu")
    if world == 1:
        return Context(device=target)
    if not dist.is_initialized():
        dist.init_process_group("nccl" if target.type == "cuda" else "gloo")
    return Context(dist.get_rank(), dist.get_world_size(), target)


def shard(items: list, ctx: Context) -> list:
    """This rank's contiguous slice of a global batch (its length must divide by the world size)."""
    if len(items) % ctx.world:
        raise ValueError(f"a batch of {len(items)} does not split over {ctx.world} ranks")
    n = len(items) // ctx.world
    return items[ctx.rank * n : (ctx.rank + 1) * n]


def broadcast(obj: Any, ctx: Context) -> Any:
    """Rank 0's ``obj`` on every rank."""
    if not ctx.distributed:
        return obj
    box = [obj]
    dist.broadcast_object_list(box, src=0)
    return box[0]


def gather(x: torch.Tensor, ctx: Context) -> torch.Tensor:
    """Concatenation of every rank's ``x`` (rank order), differentiable."""
    if not ctx.distributed:
        return x
    if not x.is_floating_point():  # labels: nothing to differentiate
        parts = [torch.empty_like(x) for _ in range(ctx.world)]
        dist.all_gather(parts, x.contiguous())
        return torch.cat(parts)
    return torch.cat(dist_nn.all_gather(x), dim=0)


def mean_over_ranks(values: dict[str, float], ctx: Context) -> dict[str, float]:
    """Per-step loss parts averaged over ranks (equal local batches: the global means)."""
    if not ctx.distributed:
        return values
    t = torch.tensor([values[k] for k in sorted(values)], dtype=torch.float64)
    dist.all_reduce(t)
    return {k: float(v) / ctx.world for k, v in zip(sorted(values), t)}


class GlobalBatchNorm(nn.modules.batchnorm._BatchNorm):
    """BatchNorm over the global batch in training mode (sum, sum of squares, count all-reduced);
    the usual BatchNorm in eval mode. Same parameters and buffers, so the same state dict."""

    def _check_input_dim(self, input: torch.Tensor) -> None:
        if input.dim() not in (2, 4):
            raise ValueError(f"expected 2D or 4D input, got {input.dim()}D")

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not self.training or not self.track_running_stats:
            return super().forward(x)
        dims = [0, *range(2, x.dim())]
        c = x.shape[1]
        local = torch.cat([x.sum(dims), (x * x).sum(dims), x.new_full((1,), x.numel() / c)])
        total = dist_nn.all_reduce(local)
        n = total[-1]
        mean = total[:c] / n
        var = total[c : 2 * c] / n - mean * mean
        with torch.no_grad():
            self.num_batches_tracked += 1
            m = self.momentum if self.momentum is not None else 1.0 / float(self.num_batches_tracked)
            self.running_mean.mul_(1 - m).add_(mean.detach(), alpha=m)
            self.running_var.mul_(1 - m).add_(var.detach() * n / (n - 1), alpha=m)
        shape = [1, c] + [1] * (x.dim() - 2)
        y = (x - mean.view(shape)) * torch.rsqrt(var.view(shape) + self.eps)
        return y * self.weight.view(shape) + self.bias.view(shape) if self.affine else y


def convert_batchnorm(module: nn.Module) -> nn.Module:
    """Swap every BatchNorm1d/2d in ``module`` for a :class:`GlobalBatchNorm` sharing its tensors."""
    for name, child in module.named_children():
        if isinstance(child, (nn.BatchNorm1d, nn.BatchNorm2d)):
            new = GlobalBatchNorm(child.num_features, child.eps, child.momentum, child.affine,
                                  child.track_running_stats)
            if child.affine:
                new.weight, new.bias = child.weight, child.bias
            new.running_mean, new.running_var = child.running_mean, child.running_var
            new.num_batches_tracked = child.num_batches_tracked
            new.train(child.training)
            setattr(module, name, new)
        else:
            convert_batchnorm(child)
    return module


class TrainForward(nn.Module):
    """``model.forward_train`` as a forward(), which DDP wraps (it hooks ``forward`` only)."""

    def __init__(self, model: nn.Module) -> None:
        super().__init__()
        self.model = model

    def forward(self, images: torch.Tensor):
        out = self.model.forward_train(images)
        return out.logits, out.bottlenecks, out.metric_feature
