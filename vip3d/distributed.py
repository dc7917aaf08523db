"""Data-parallel training under `torchrun`: the process group, each rank's share of a batch, and
loss normalisers taken over the global batch.

`torchrun --nproc-per-node N vip3d train ...` starts N processes (ranks) with RANK, WORLD_SIZE and
LOCAL_RANK set; ``setup`` joins them into one process group (gloo on CPU, nccl on GPU). Every step
draws one batch of ``train.batch_size`` clips (the global batch, as in one process); rank r trains on
its ``batch_size / N`` contiguous clips and DistributedDataParallel averages the gradients.

The loss terms are normalised by counts of the whole batch (matched queries, agents with a future,
heatmap centres...), as DETR normalises by the boxes of all GPUs: a rank's term is
``local_sum / (global_count / N)``, so the average over the ranks that DDP takes is
``global_sum / global_count``, the term of one process on the whole batch. ``batch_div`` and
``batch_mean`` do this while ``global_batch()`` is active (the training step); elsewhere, and in one
process, they are the plain expressions, bit for bit. Every rank calls them the same number of times
(one all-reduce each), so a loss function must not return early on one rank only.
"""
from __future__ import annotations

import contextlib
import datetime
import os
from dataclasses import dataclass

import torch
import torch.distributed as dist

from vip3d.errors import UserError

_ACTIVE = False  # inside ``global_batch()`` of a run with several ranks


@dataclass(frozen=True)
class Ranks:
    """Where this process stands in the run.

    Attributes:
        rank: this process's index, 0 ... world - 1 (rank 0 writes checkpoints, logs and progress).
        world: number of processes (1: no process group).
        device: the torch device this rank trains on (cuda:LOCAL_RANK under nccl).
    """

    rank: int = 0
    world: int = 1
    device: str = "cpu"

    @property
    def is_main(self) -> bool:
        """True on the rank that writes."""
        return self.rank == 0

    def share(self, batch: list) -> list:
        """This rank's contiguous part of one global batch (its length divisible by ``world``)."""
        n = len(batch) // self.world
        return batch[self.rank * n:(self.rank + 1) * n]


def setup(device: str) -> Ranks:
    """Join the process group torchrun describes in the environment (nothing without WORLD_SIZE > 1)."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return Ranks(device=device)
    rank, local = int(os.environ["RANK"]), int(os.environ.get("LOCAL_RANK", "0"))
    cuda = device.startswith("cuda")
    if cuda:
        device = f"cuda:{local}"
        torch.cuda.set_device(device)
    if not dist.is_initialized():
        # a long validation on rank 0 keeps the others waiting at their next collective
        dist.init_process_group("nccl" if cuda else "gloo", timeout=datetime.timedelta(minutes=60))
    return Ranks(rank=rank, world=world, device=device)


def teardown(ranks: Ranks) -> None:
    """Leave the process group ``setup`` joined."""
    if ranks.world > 1 and dist.is_initialized():
        dist.destroy_process_group()


def check_batch(batch_size: int, num_clips: int, ranks: Ranks) -> None:
    """UserError unless the global batch splits evenly over the ranks and the data fills it."""
    if ranks.world == 1:
        return
    if batch_size % ranks.world:
        raise UserError(f"train.batch_size {batch_size} (the global batch) does not split over {ranks.world} "
                        f"processes; use a multiple of {ranks.world}")
    if num_clips < batch_size:
        raise UserError(f"the train split has {num_clips} clips, fewer than one global batch of {batch_size}")


@contextlib.contextmanager
def global_batch(ranks: Ranks):
    """Normalise ``batch_div`` / ``batch_mean`` over all ranks' clips inside this block."""
    global _ACTIVE
    previous, _ACTIVE = _ACTIVE, ranks.world > 1
    try:
        yield
    finally:
        _ACTIVE = previous


def active() -> bool:
    """True while losses are normalised over the global batch (loss functions must then not return
    early on an empty local batch: the other ranks wait for their all-reduce)."""
    return _ACTIVE


def _global_count(count, like: torch.Tensor) -> torch.Tensor:
    """The sum of ``count`` over the ranks, as a 0-d tensor of ``like``'s dtype and device."""
    total = torch.as_tensor(count, dtype=like.dtype, device=like.device).detach().clone().reshape(())
    dist.all_reduce(total)
    return total


def batch_div(total: torch.Tensor, count, min_count: float | None = None) -> torch.Tensor:
    """``total / count`` with the count of the global batch (clamped below at ``min_count``); 0 when
    no rank counted anything. Outside ``global_batch``: ``total / count`` as given."""
    if not _ACTIVE:
        if min_count is not None:
            count = count.clamp_min(min_count)
        return total / count
    g = _global_count(count, total)
    if min_count is not None:
        g = g.clamp_min(min_count)
    world = dist.get_world_size()
    return torch.where(g > 0, total * world / torch.where(g > 0, g, 1), total * 0)


def batch_mean(values: torch.Tensor) -> torch.Tensor:
    """``values.mean()`` over the values of all ranks (outside ``global_batch``: ``values.mean()``)."""
    if not _ACTIVE:
        return values.mean()
    return batch_div(values.sum(), values.numel())


def mean_over_ranks(values: dict[str, float], ranks: Ranks) -> dict[str, float]:
    """Each value averaged over the ranks (a term of the global batch: see the module docstring)."""
    if ranks.world == 1 or not values:
        return values
    t = torch.tensor(list(values.values()), dtype=torch.float64, device=ranks.device)
    dist.all_reduce(t)
    return {k: float(v) / ranks.world for k, v in zip(values, t.tolist())}


def sum_over_ranks(value: float, ranks: Ranks) -> float:
    """``value`` summed over the ranks."""
    if ranks.world == 1:
        return value
    t = torch.tensor([value], dtype=torch.float64, device=ranks.device)
    dist.all_reduce(t)
    return float(t[0])


def gather_objects(obj, ranks: Ranks) -> list:
    """Every rank's ``obj``, in rank order (on every rank)."""
    if ranks.world == 1:
        return [obj]
    out = [None] * ranks.world
    dist.all_gather_object(out, obj)
    return out


def any_rank(flag: bool, ranks: Ranks) -> bool:
    """True if ``flag`` is True on any rank (so that all ranks take the same branch)."""
    if ranks.world == 1:
        return flag
    t = torch.tensor([1.0 if flag else 0.0], device=ranks.device)
    dist.all_reduce(t, op=dist.ReduceOp.MAX)
    return bool(t[0] > 0)


def barrier(ranks: Ranks) -> None:
    """Wait for every rank."""
    if ranks.world > 1:
        dist.barrier()
