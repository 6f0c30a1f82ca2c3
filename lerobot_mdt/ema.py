"""Exponential moving average of a model's weights, with the warm-up decay of the MDT code."""

from __future__ import annotations

import torch
from torch import nn


def ema_decay(step: int, power: float = 2.0 / 3.0, max_decay: float = 0.9999) -> float:
    """1 - (1 + step)^(-power), capped at max_decay (docs/mdt.md): small early, so the average tracks."""
    return min(1.0 - (1.0 + step) ** -power, max_decay)


@torch.no_grad()
def update_ema(ema_model: nn.Module, model: nn.Module, decay: float) -> None:
    """ema <- decay * ema + (1 - decay) * model, for every floating-point parameter and buffer."""
    ema_state = ema_model.state_dict()
    for name, value in model.state_dict().items():
        target = ema_state[name]
        if target.is_floating_point():
            target.lerp_(value, 1.0 - decay)
        else:
            target.copy_(value)
