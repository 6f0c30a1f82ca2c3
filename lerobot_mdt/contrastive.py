"""Latent goal alignment: a symmetric InfoNCE (CLIP) loss between two views of the same samples."""

from __future__ import annotations

import torch
import torch.distributed as dist
import torch.nn.functional as F
from torch import Tensor


def gather_with_grad(x: Tensor) -> Tensor:
    """Concatenate x (B, D) from every process, keeping the gradient of the local part.

    Outside distributed training this is the identity. All ranks must pass the same B.
    """
    if not (dist.is_available() and dist.is_initialized()) or dist.get_world_size() == 1:
        return x
    gathered = [torch.zeros_like(x) for _ in range(dist.get_world_size())]
    dist.all_gather(gathered, x.detach())
    gathered[dist.get_rank()] = x
    return torch.cat(gathered, dim=0)


def symmetric_info_nce(a: Tensor, b: Tensor, logit_scale: Tensor) -> Tensor:
    """CLIP's loss: rows of a and b (B, D) are positives when they share an index; every other row
    of the other view, from every process, is a negative. logit_scale is log(1 / temperature)."""
    a = gather_with_grad(F.normalize(a, dim=-1))
    b = gather_with_grad(F.normalize(b, dim=-1))
    logits = logit_scale.exp() * a @ b.t()
    targets = torch.arange(a.shape[0], device=a.device)
    return (F.cross_entropy(logits, targets) + F.cross_entropy(logits.t(), targets)) / 2
