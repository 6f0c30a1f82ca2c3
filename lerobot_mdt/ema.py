"""Exponential moving average of a model's weights, with the warm-up decay of the MDT code.

MDT keeps its own average (`MDTPolicy.update`, which lerobot-train calls after every optimiser
update) rather than lerobot-train's `--ema.*`, which a policy cannot turn on by default; docs/mdt.md,
"EMA", says why. The two must not both run on one policy: `refuse_trainer_ema` stops that.
"""

from __future__ import annotations

from collections.abc import Sequence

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


def refuse_trainer_ema(args: Sequence[str]) -> None:
    """Raise if the command line `args` turns on lerobot-train's EMA (`--ema.type=...`, `--ema.<field>=...`)
    for a policy that keeps MDT's own: acting would use MDT's average and ignore the one asked for."""
    flags = [arg for arg in args if arg == "--ema" or arg.startswith(("--ema.", "--ema="))]
    if flags:
        raise ValueError(
            f"{' '.join(flags)} turns on lerobot-train's EMA, but this MDT policy keeps its own (MDTConfig."
            "use_ema=True, decay 1 - (1 + step)^(-ema_power) capped at ema_max_decay), which acting uses. "
            "Drop the --ema.* flags to train with MDT's, or pass --policy.use_ema=false to use lerobot-train's "
            "(its weights are then in the checkpoint's pretrained_model_ema/)."
        )
