"""Latent goal alignment: a symmetric InfoNCE (CLIP) loss between two views of the same samples."""

from __future__ import annotations

import torch
import torch.distributed as dist
import torch.nn.functional as F
from torch import Tensor


def gather_with_grad(x: Tensor) -> Tensor:
    """Concatenate x (B_rank, D) from every process in rank order, keeping the gradient of the local
    part. Ranks may hold different numbers of rows (labelled samples differ per rank), none included.

    Outside distributed training this is the identity. Every rank must call it the same number of times.
    """
    if not (dist.is_available() and dist.is_initialized()) or dist.get_world_size() == 1:
        return x
    world = dist.get_world_size()
    sizes = [torch.zeros(1, dtype=torch.long, device=x.device) for _ in range(world)]
    dist.all_gather(sizes, torch.tensor([x.shape[0]], device=x.device))
    rows = [int(size) for size in sizes]
    padded = x.new_zeros((max(rows), *x.shape[1:]))
    padded[: x.shape[0]] = x.detach()
    gathered = [torch.zeros_like(padded) for _ in range(world)]
    dist.all_gather(gathered, padded)
    parts = [part[:n] for part, n in zip(gathered, rows, strict=True)]
    parts[dist.get_rank()] = x
    return torch.cat(parts, dim=0)


def symmetric_info_nce(a: Tensor, b: Tensor, logit_scale: Tensor) -> Tensor:
    """CLIP's loss: rows of a and b (B, D) are positives when they share an index; every other row
    of the other view, from every process, is a negative. logit_scale is log(1 / temperature).
    Fewer than two pairs over all processes leave nothing to contrast: the loss is 0 (still a
    function of the inputs, so that every rank runs the same backward)."""
    a = gather_with_grad(F.normalize(a, dim=-1))
    b = gather_with_grad(F.normalize(b, dim=-1))
    if a.shape[0] < 2:
        return (a.sum() + b.sum()) * logit_scale * 0.0
    logits = logit_scale.exp() * a @ b.t()
    targets = torch.arange(a.shape[0], device=a.device)
    return (F.cross_entropy(logits, targets) + F.cross_entropy(logits.t(), targets)) / 2
