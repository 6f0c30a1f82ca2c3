"""A snapshot of the CALVIN tabletop that the task oracles read.

The env produces one with `CalvinEnv.scene_state()`; tests build them by hand. Keeping the
oracles on this plain value (rather than on PyBullet ids) makes every task a pure function of
(start, now) that can be checked without a simulator.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

BLOCK_COLORS = ("red", "blue", "pink")

# Names of the things a block can touch, as they appear in `BlockState.contacts`.
ROBOT = "robot"
DESK = "desk"  # the desk top and the rest of the desk's fixed body
SHELF = "shelf"  # the plank inside the sliding cabinet ("slider" in task names)
DRAWER = "drawer"
SLIDE_DOOR = "slide_door"
BUTTON = "button"
SWITCH = "switch"
FLOOR = "floor"
BLOCK_PARTS = tuple(f"{c}_block" for c in BLOCK_COLORS)


@dataclass(frozen=True)
class BlockState:
    pos: np.ndarray  # (3,) world xyz, metres
    euler: np.ndarray  # (3,) PyBullet Euler xyz, radians
    lin_vel: np.ndarray = field(default_factory=lambda: np.zeros(3))  # (3,) m/s
    ang_vel: np.ndarray = field(default_factory=lambda: np.zeros(3))  # (3,) rad/s, world frame
    contacts: frozenset[str] = frozenset()  # names above; another block as "<color>_block"


@dataclass(frozen=True)
class SceneState:
    slider: float  # sliding door joint, m (+q moves the door to world -x)
    drawer: float  # drawer joint, m (+q opens toward the robot)
    button: float  # button joint, m (+q pressed down)
    switch: float  # switch joint, m (+q up and back)
    lightbulb: int  # 0/1
    led: int  # 0/1
    blocks: dict[str, BlockState]  # keyed by colour: "red", "blue", "pink"
    # The bodies the robot touches, as CALVIN's robot info lists them: one name per body, so any
    # link of the desk is DESK, the ground FLOOR, a block "<color>_block".
    robot_contacts: frozenset[str] = frozenset()
