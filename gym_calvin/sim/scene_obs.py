"""CALVIN's `scene_obs` vector (24) and its block order, without PyBullet.

`scene_obs` is slide, drawer, button and switch joints, lightbulb (0/1), LED (0/1), then three
blocks (xyz + Euler xyz each) in the scene's own block order (`assets.block_order`).
`to_rgb_order` and `from_rgb_order` convert between that and the red, blue, pink order that the
LeRobot-facing `environment_state` always uses, so that data from scenes A-D mix.
"""

from __future__ import annotations

import functools

import numpy as np

from gym_calvin.sim import assets
from gym_calvin.sim.state import BLOCK_COLORS

SCENE_OBS_DIM = 24
BLOCKS_START = 6  # index of the first block in scene_obs
BLOCK_DIM = 6


@functools.cache
def _block_permutation(scene: str) -> np.ndarray:
    """Index array that reorders a scene_obs from CALVIN's block order to red, blue, pink."""
    order = assets.block_order(scene)
    index = list(range(BLOCKS_START))
    for color in BLOCK_COLORS:
        start = BLOCKS_START + BLOCK_DIM * order.index(color)
        index.extend(range(start, start + BLOCK_DIM))
    return np.array(index)


def _checked(scene_obs: np.ndarray) -> np.ndarray:
    scene_obs = np.asarray(scene_obs)
    if scene_obs.shape[-1] != SCENE_OBS_DIM:
        raise ValueError(f"scene_obs must have {SCENE_OBS_DIM} values in its last axis, got shape {scene_obs.shape}")
    return scene_obs


def to_rgb_order(scene_obs: np.ndarray, scene: str) -> np.ndarray:
    """scene_obs (..., 24) in CALVIN's block order of `scene` -> blocks as red, blue, pink."""
    return _checked(scene_obs)[..., _block_permutation(scene)]


def from_rgb_order(scene_obs: np.ndarray, scene: str) -> np.ndarray:
    """Inverse of `to_rgb_order`: blocks as red, blue, pink -> CALVIN's block order of `scene`."""
    return _checked(scene_obs)[..., np.argsort(_block_permutation(scene))]
