"""Batches for MDT: feature keys and where goals travel, and the checks that turn a batch's entries
into model inputs (each bad entry gets an error that names it)."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

from .configuration_mdt import MDTConfig
from .encoders import random_shift

GOAL_PREFIX = "observation.goal."  # observation.* keys pass LeRobot's processors untouched when not features
# A goal image travels as a camera named "goal", which is what LeRobot makes of an env's `pixels/goal`.
GOAL_IMAGE = "observation.images.goal"
GOAL_STATE = GOAL_PREFIX + "state"
GOAL_ENV_STATE = GOAL_PREFIX + "environment_state"
# The frozen image tower's embedding of a training sample's goal frame (B, embed_dim), looked up in the cache.
GOAL_IMAGE_EMBEDDING = GOAL_PREFIX + "image_embedding"
TASK = "task"
# The last frame of a labelled training sample's window (its goal frame; -1: none), set by
# `LabelledShareDataset`: with overlapping windows a frame's own `task` run need not be the sample's.
GOAL_WINDOW_END = GOAL_PREFIX + "window_end"


def module_name(key: str) -> str:
    """A feature key as a ModuleDict name ('observation.images.static' -> 'static')."""
    return key.rsplit(".", 1)[-1]


def static_camera_key(camera_keys: list[str]) -> str | None:
    """The camera whose frames serve as goal images: the one named "static", else the first."""
    return next((k for k in camera_keys if "static" in k), camera_keys[0] if camera_keys else None)


def goal_key(feature_key: str) -> str:
    """Where the goal version of a state feature travels ('observation.state' -> 'observation.goal.state')."""
    return GOAL_PREFIX + module_name(feature_key)


def batch_rows(batch: dict) -> tuple[int, torch.device]:
    """The number of samples in `batch` and their device, read from an observation: LeRobot's preprocessor
    gives one sample's observations a batch dimension but leaves an action chunk it carries (a dataset item
    read with delta_timestamps: (chunk_size, action_dim)) as it is."""
    for key, value in batch.items():
        if key.startswith("observation.") and isinstance(value, Tensor) and value.ndim > 0:
            return value.shape[0], value.device
    raise ValueError(f"an MDT batch needs an observation.* tensor; this one has {sorted(batch)}")


def select_rows(batch: dict, mask: Tensor) -> dict:
    """The batch restricted to the rows where mask is True (tensors and per-sample lists alike)."""
    n = mask.shape[0]
    rows = mask.nonzero(as_tuple=True)[0].tolist()
    out = {}
    for key, value in batch.items():
        if isinstance(value, Tensor) and value.ndim > 0 and value.shape[0] == n:
            out[key] = value[mask]
        elif isinstance(value, list) and len(value) == n:
            out[key] = [value[i] for i in rows]
        else:
            out[key] = value
    return out


def language_mask(batch: dict, batch_size: int, device: torch.device) -> Tensor:
    """Which samples carry an instruction (a non-empty `task`)."""
    tasks = batch.get(TASK)
    if tasks is None:
        return torch.zeros(batch_size, dtype=torch.bool, device=device)
    if isinstance(tasks, str):
        tasks = [tasks] * batch_size
    return torch.tensor([bool(t.strip()) for t in tasks], dtype=torch.bool, device=device)


def checked_state(batch: dict[str, Tensor], key: str, config: MDTConfig) -> Tensor:
    """The state feature `key` (B, D), or an error that names what is wrong with it."""
    if key not in batch:
        raise ValueError(f"the batch lacks the state feature {key!r} that this MDT policy uses")
    state = batch[key].flatten(1) if batch[key].ndim > 2 else batch[key]
    expected = config.input_features[key].shape[0]
    if state.shape[-1] != expected:
        raise ValueError(f"{key!r} has {state.shape[-1]} values per sample; this MDT policy was built for {expected}")
    if not torch.isfinite(state).all():
        raise ValueError(f"{key!r} contains NaN or inf values")
    return state


def checked_image(batch: dict[str, Tensor], key: str, config: MDTConfig, camera_keys: list[str]) -> Tensor:
    """The camera `key`'s images (B, C, H, W), or an error that names what is wrong with them."""
    if key not in batch:
        raise ValueError(
            f"the batch lacks camera {key!r}; this MDT policy uses {camera_keys} "
            f"(batch keys: {sorted(k for k in batch if k.startswith('observation.'))})"
        )
    images = batch[key]
    if images.ndim == 5:  # (B, n_obs_steps=1, C, H, W)
        images = images[:, -1]
    expected = tuple(config.input_features[key].shape)
    if images.ndim != 4 or tuple(images.shape[1:]) != expected:
        raise ValueError(f"camera {key!r} has shape {tuple(images.shape[1:])}, expected {expected} (C, H, W)")
    return images


def prepare_image(images: Tensor, key: str, config: MDTConfig, augment: bool) -> Tensor:
    """Images resized to their camera's encoder size and, when augmenting, randomly shifted."""
    c = config
    is_gripper = "gripper" in key
    size = c.gripper_image_size if is_gripper else c.static_image_size
    if images.shape[-1] != size or images.shape[-2] != size:
        images = F.interpolate(images, size=(size, size), mode="bilinear", align_corners=False)
    if augment:
        images = random_shift(images, c.gripper_shift_pad if is_gripper else c.static_shift_pad)
    return images
