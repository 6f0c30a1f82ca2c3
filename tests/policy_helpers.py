"""Small random MDT policies and batches for the tests."""

from __future__ import annotations

import torch
from lerobot.configs import FeatureType, PolicyFeature

from lerobot_mdt import MDTConfig, MDTPolicy, make_mdt_pre_post_processors
from mdt_jobs.benchmark.policies import TINY_MDT

STATIC = "observation.images.static"
GRIPPER = "observation.images.gripper"
TASKS = ["open the drawer", "", "press the button", ""]

# Small random towers (no download) on the CPU, at the benchmark's tiny sizes.
TINY = {**TINY_MDT, "clip_pretrained": "random", "voltron_path": "random", "device": "cpu"}


def tiny_policy_args(preset: str) -> list[str]:
    """`lerobot-train` arguments for a tiny MDT of `preset` (its language tower stays the preset's)."""
    sizes = ("hidden_dim", "n_heads", "n_encoder_layers", "n_decoder_layers", "static_image_size", "gripper_image_size")
    return [
        "--policy.type=mdt",
        f"--policy.preset={preset}",
        *(f"--policy.{name}={TINY[name]}" for name in sizes),
        "--policy.clip_pretrained=random",
        "--policy.voltron_path=random",
        "--policy.device=cpu",
    ]


def features(cameras: bool = True) -> dict[str, PolicyFeature]:
    f = {
        "observation.state": PolicyFeature(FeatureType.STATE, (15,)),
        "observation.environment_state": PolicyFeature(FeatureType.ENV, (24,)),
    }
    if cameras:
        f[STATIC] = PolicyFeature(FeatureType.VISUAL, (3, 200, 200))
        f[GRIPPER] = PolicyFeature(FeatureType.VISUAL, (3, 84, 84))
    return f


def tiny_config(preset: str = "cpu", **overrides) -> MDTConfig:
    kwargs = {**TINY, "preset": preset, "input_features": features(preset != "cpu")}
    kwargs["output_features"] = {"action": PolicyFeature(FeatureType.ACTION, (7,))}
    if preset in ("paper_d", "paper_abcd", "code_mdtv"):
        kwargs["static_image_size"] = 224  # Voltron's ViT-S/16 input
    kwargs.update(overrides)
    return MDTConfig(**kwargs)


def tiny_policy(preset: str = "cpu", **overrides) -> tuple[MDTPolicy, object, object]:
    config = tiny_config(preset, **overrides)
    policy = MDTPolicy(config)
    pre, post = make_mdt_pre_post_processors(config)
    return policy, pre, post


def raw_batch(config: MDTConfig, batch_size: int = 4, seed: int = 0, tasks: list[str] | None = None) -> dict:
    """A batch as the dataset gives it, with goals for the samples that have no language."""
    g = torch.Generator().manual_seed(seed)
    batch = {
        "observation.state": torch.randn(batch_size, 15, generator=g),
        "observation.environment_state": torch.randn(batch_size, 24, generator=g),
        "observation.goal.state": torch.randn(batch_size, 15, generator=g),
        "observation.goal.environment_state": torch.randn(batch_size, 24, generator=g),
        "action": torch.rand(batch_size, config.chunk_size, 7, generator=g) * 2 - 1,
        "action_is_pad": torch.zeros(batch_size, config.chunk_size, dtype=torch.bool),
        "task": list(tasks if tasks is not None else (TASKS * batch_size)[:batch_size]),
    }
    if config.image_features:
        batch[STATIC] = torch.rand(batch_size, 3, 200, 200, generator=g)
        batch[GRIPPER] = torch.rand(batch_size, 3, 84, 84, generator=g)
        batch["observation.images.goal"] = torch.rand(batch_size, 3, 200, 200, generator=g)
    return batch
