"""CALVIN's 34 task oracles, one function per task family (`protocol.task_specs`).

A task is done when the scene changed in a defining way between the start of the subtask and now.
Every oracle is a pure function of two `SceneState` snapshots; the thresholds are CALVIN's
(mees/calvin_env `conf/tasks/new_playtable_tasks.yaml` and `calvin_env/envs/tasks.py`).

`SceneState` carries what CALVIN's Tasks read: block poses, linear and angular velocities, each
block's contacts and the bodies the robot touches. One difference remains in how contacts are
found: CALVIN reads the solver's contact points of the last physics step; a `SceneState`'s are the
parts within 1 mm by a geometric query (`TabletopScene.touching`). After a reset, whose world is
freshly built, the solver has contact points only from the second physics step on, so the start
snapshot could not be taken from them. Tasks whose end is a release (place, stack, unstack, lift
from the slider) can succeed a few steps later here than in CALVIN; within CALVIN's 360 steps per
subtask that changes a success only where it comes in the last few steps.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from functools import partial

import numpy as np

from gym_calvin.protocol.task_specs import TASK_SPECS, check_task_name
from gym_calvin.sim.state import BLOCK_PARTS, DESK, DRAWER, ROBOT, SHELF, SceneState

# Thresholds from calvin_env conf/tasks/new_playtable_tasks.yaml and the defaults in
# calvin_env/envs/tasks.py.
ROTATE_MIN_DEG = 60.0  # rotate_object z_degrees
ROTATE_MAX_DEG = 180.0  # rotate_object z_threshold
ROTATE_TILT_MAX_DEG = 30.0  # rotate_object x_y_threshold
ROTATE_MAX_MOVE = 0.1  # rotate_object movement_threshold, m
PUSH_MIN_DX = 0.1  # push_object x_direction, m
SLIDER_MIN_MOVE = 0.15  # move_door_rel base__slide, m
DRAWER_MIN_MOVE = 0.12  # move_door_rel base__drawer, m
LIFT_MIN_DZ = {"table": 0.05, "slider": 0.03, "drawer": 0.05}  # lift_object z_direction, m
STACK_MAX_VEL = 1.0  # stack_objects / unstack_objects max_vel, for m/s and rad/s alike

# Which contact part a block rests on for lift_{color}_block_{surface}.
LIFT_SURFACES = {"table": DESK, "slider": SHELF, "drawer": DRAWER}
# Which contact part place_in_{surface} puts the held block on.
PLACE_SURFACES = {"slider": SHELF, "drawer": DRAWER}

TaskOracle = Callable[[SceneState, SceneState], bool]


def _rotation_matrix(euler: np.ndarray) -> np.ndarray:
    """PyBullet's Euler convention: roll about world x, then pitch about y, then yaw about z."""
    cr, cp, cy = np.cos(euler)
    sr, sp, sy = np.sin(euler)
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return rz @ ry @ rx


def relative_rotation_deg(start_euler: np.ndarray, now_euler: np.ndarray) -> np.ndarray:
    """Euler xyz (degrees) of the world-frame rotation that takes the start orientation to now."""
    r = _rotation_matrix(now_euler) @ _rotation_matrix(start_euler).T
    x = math.atan2(r[2, 1], r[2, 2])
    y = math.asin(float(np.clip(-r[2, 0], -1.0, 1.0)))
    z = math.atan2(r[1, 0], r[0, 0])
    return np.degrees([x, y, z])


def rotate_block(start: SceneState, now: SceneState, *, color: str, direction: str) -> bool:
    """Turned about z by 60-180 deg (left = counter-clockwise), barely tilted or moved, and resting
    on something other than the robot at the end."""
    block_start, block_now = start.blocks[color], now.blocks[color]
    if np.linalg.norm(block_now.pos - block_start.pos) > ROTATE_MAX_MOVE:
        return False
    if not block_now.contacts - {ROBOT}:
        return False
    x, y, z = relative_rotation_deg(block_start.euler, block_now.euler)
    if direction == "left":
        turned = ROTATE_MIN_DEG < z < ROTATE_MAX_DEG
    else:
        turned = -ROTATE_MAX_DEG < z < -ROTATE_MIN_DEG
    return turned and abs(x) < ROTATE_TILT_MAX_DEG and abs(y) < ROTATE_TILT_MAX_DEG


def push_block(start: SceneState, now: SceneState, *, color: str, direction: str) -> bool:
    """Moved more than 0.1 m along world x (right = +x) while keeping its supports: it touches
    something besides the robot at both ends and everything it touched at the start."""
    block_start, block_now = start.blocks[color], now.blocks[color]
    support_start = block_start.contacts - {ROBOT}
    support_now = block_now.contacts - {ROBOT}
    if not support_start or not support_now or not support_start <= support_now:
        return False
    dx = block_now.pos[0] - block_start.pos[0]
    return dx > PUSH_MIN_DX if direction == "right" else dx < -PUSH_MIN_DX


def _joint_moved(joint: str, min_change: float, start: SceneState, now: SceneState) -> bool:
    """The joint moved by more than `min_change` (a signed threshold)."""
    change = getattr(now, joint) - getattr(start, joint)
    return change > min_change if min_change > 0 else change < min_change


def move_slider(start: SceneState, now: SceneState, *, direction: str) -> bool:
    """The sliding door moved by more than 0.15 m to the left (+q) or right."""
    return _joint_moved("slider", SLIDER_MIN_MOVE if direction == "left" else -SLIDER_MIN_MOVE, start, now)


def move_drawer(start: SceneState, now: SceneState, *, direction: str) -> bool:
    """The drawer opened (+q) or closed by more than 0.12 m."""
    return _joint_moved("drawer", DRAWER_MIN_MOVE if direction == "open" else -DRAWER_MIN_MOVE, start, now)


def lift_block(start: SceneState, now: SceneState, *, color: str, surface: str) -> bool:
    """Rested on `surface` at the start, is now held up by the robot alone and is higher."""
    block_start, block_now = start.blocks[color], now.blocks[color]
    return (
        LIFT_SURFACES[surface] in block_start.contacts
        and block_now.contacts == {ROBOT}
        and block_now.pos[2] - block_start.pos[2] > LIFT_MIN_DZ[surface]
    )


def held_block(state: SceneState) -> str | None:
    """The colour of the block the robot holds up alone: the robot touches that one body and
    nothing else (not the desk either), and the block touches only the robot."""
    if len(state.robot_contacts) != 1:
        return None
    (body,) = state.robot_contacts
    color = body.removesuffix("_block")
    if color not in state.blocks or state.blocks[color].contacts != {ROBOT}:
        return None
    return color


def place_block(start: SceneState, now: SceneState, *, surface: str) -> bool:
    """The block the robot held alone at the start is released and touches the shelf ("slider")
    or the drawer."""
    destination = PLACE_SURFACES[surface]
    color = held_block(start)
    if color is None:
        return False
    contacts_now = now.blocks[color].contacts
    return ROBOT not in contacts_now and destination in contacts_now


def push_into_drawer(start: SceneState, now: SceneState) -> bool:
    """Some block went from lying on the desk alone into the drawer. CALVIN's robot check compares the
    robot's id with (body, link) pairs and so never fails: the robot may still touch the block."""
    for color in start.blocks:
        if start.blocks[color].contacts == {DESK} and DRAWER in now.blocks[color].contacts:
            return True
    return False


def _at_rest(block) -> bool:
    """Every component of the linear (m/s) and angular (rad/s) velocity below STACK_MAX_VEL."""
    return bool(np.all(np.abs(block.lin_vel) < STACK_MAX_VEL) and np.all(np.abs(block.ang_vel) < STACK_MAX_VEL))


def stack_block(start: SceneState, now: SceneState) -> bool:
    """Some block that touched no block at the start now rests on blocks only, nearly at rest."""
    blocks = set(BLOCK_PARTS)
    for color in start.blocks:
        block_now = now.blocks[color]
        if (
            not start.blocks[color].contacts & blocks
            and block_now.contacts & blocks
            and block_now.contacts <= blocks
            and _at_rest(block_now)
        ):
            return True
    return False


def unstack_block(start: SceneState, now: SceneState) -> bool:
    """Some block that touched blocks only at the start (nearly at rest) touches no block now."""
    blocks = set(BLOCK_PARTS)
    for color in start.blocks:
        block_start = start.blocks[color]
        if (
            block_start.contacts & blocks
            and block_start.contacts <= blocks
            and not now.blocks[color].contacts & blocks
            and _at_rest(block_start)
        ):
            return True
    return False


def toggle_light(start: SceneState, now: SceneState, *, light: str, on: bool) -> bool:
    """The light's logical state went off -> on (or on -> off)."""
    return getattr(start, light) == int(not on) and getattr(now, light) == int(on)


FAMILY_ORACLES: dict[str, Callable[..., bool]] = {
    "rotate_block": rotate_block,
    "push_block": push_block,
    "move_slider": move_slider,
    "move_drawer": move_drawer,
    "lift_block": lift_block,
    "place_block": place_block,
    "stack_block": stack_block,
    "unstack_block": unstack_block,
    "toggle_light": toggle_light,
    "push_into_drawer": push_into_drawer,
}
TASK_ORACLES: dict[str, TaskOracle] = {
    name: partial(FAMILY_ORACLES[spec.family], **spec.args) for name, spec in TASK_SPECS.items()
}


def is_task_done(task: str, start: SceneState, now: SceneState) -> bool:
    """Whether `task` was completed between the subtask's start state and the current state."""
    check_task_name(task)
    return TASK_ORACLES[task](start, now)
