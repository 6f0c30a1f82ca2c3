"""One plan per task family of CALVIN's 34 tasks, on the play agent's motion primitives.

Each plan is a few tool-pose waypoints (approach, contact, manipulate, retreat) read off the true
state; every waypoint, speed, pause and grasp choice is drawn at random, so that one task yields many
different trajectories, as human play does. `FAMILY_PLANS` maps each family of
`gym_calvin.protocol.task_specs` to its plan, called with the agent and the task's arguments.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator

import numpy as np
from scipy.spatial.transform import Rotation

from gym_calvin.play.motion import CLOSE, OPEN, Hand
from gym_calvin.play.scene_queries import (
    FINGER_HALF_THICKNESS,
    JOINT_END_MARGIN,
    PUSH_FINGER_START,
    forward_rotation,
    grasp_yaws,
    nearest_yaw,
    tool_rotation,
    tool_yaw,
)
from gym_calvin.protocol import scene_states
from gym_calvin.sim import assets
from gym_calvin.sim.robot import wrap_to_pi
from gym_calvin.sim.state import BLOCK_COLORS, DESK, DRAWER, SLIDE_DOOR, SWITCH

# Our design unless marked otherwise: distances in metres, steps at CALVIN's 30 Hz.
FINGERTIP_BELOW_TCP = 0.018  # the finger pads end this far beyond the tool-centre point (robot.py)
# Tool x this far inside the cabinet opening: the hand, about 0.2 m wide along the finger axis,
# reaches the front faces of the walls and of the door when it leans in (at 0.085 it shoved a
# half-open door and caught the right wall, seen in play). Grasping leans in less far than placing,
# which lowers the held block from above.
CABINET_GRASP_CLEARANCE = 0.1
CABINET_PLACE_CLEARANCE = 0.115
CONTACT_SPEED_RANGE = (0.005, 0.009)  # while pushing, pulling or sliding something
APPROACH_HEIGHT = (0.05, 0.10)  # above an object before descending to it
GRASP_TCP_ABOVE_CENTER = (0.0, 0.006)  # grasp point above the block centre
LIFT_HEIGHT = {"table": (0.08, 0.14), "slider": (0.045, 0.06), "drawer": (0.13, 0.17)}
CABINET_GRASP_TILT = (0.88, 1.0)  # rad the tool leans into the cabinet to grasp (more: the forearm hits the desk)
CABINET_PLACE_TILT = (0.95, 1.15)  # and to place a held block
CABINET_BACK_OFF = 0.09  # tool y in front of a cabinet slot before reaching in
CABINET_CROSS_AHEAD = 0.08  # and further in front while crossing to it with a held block
CABINET_REACH = (0.09, 0.12)  # the last stretch into the cabinet, along the tool's heading
CABINET_GRASP_SHORT = (0.012, 0.02)  # grasp this far in front of a shelf block's centre
CABINET_GRASP_SIDE = 0.016  # and at most this far beside it along x, clear of the walls
UNCOVER_MARGIN = (0.01, 0.04)  # slide the door this much further than the hand needs
CABINET_TURN_SIGMA = 0.03  # rad, the tool's heading about straight into the cabinet
CABINET_GRASP_ABOVE = (0.008, 0.014)  # tool-centre point above a shelf block's centre: the fingertips clear the shelf
SLIDER_PUSH_TILT = (0.4, 0.6)  # rad the tool leans forward while pushing the door handle
PUSH_IN_TILT = (0.3, 0.45)  # and while pushing a block off the desk's front edge into the drawer
# The tool-centre point closes this far past the drawer handle's front face (the handle is 25 mm deep):
# well inside the band in which the grasp holds, so that a policy imitating it has room for its errors.
DRAWER_GRASP_DEPTH = (0.004, 0.01)
SWITCH_YAW = 0.0  # fingers close along the switch's axis (or at SWITCH_YAW + pi: the hand is symmetric)
SWITCH_GRIP_DEPTH = (0.0, 0.006)  # fingertips this far past the switch's centre plane, short of the rail
PREFERRED_YAW = np.pi / 2  # the neutral tool yaw: fingers close along world x
PUSH_DISTANCE = (0.13, 0.16)
# Turn a block this far: CALVIN counts 60 degrees, and a margin past it leaves room for a policy's errors.
ROTATE_ANGLE = (np.radians(85), np.radians(110))
# CALVIN task thresholds the plans aim past (tasks.py).
SLIDER_TARGET_MOVE = (0.19, 0.26)
DRAWER_TARGET_MOVE = (0.15, 0.2)
SWITCH_TARGET_MOVE = (0.07, 0.085)


def _grasp_rotation(agent: Hand, color: str, preferred: float = PREFERRED_YAW, tilt: float = 0.0) -> Rotation:
    candidates = agent.clear_grasp_yaws(color)
    if not candidates.size:
        candidates = grasp_yaws(float(agent.block(color).euler[2]), agent.is_cube(color))
    return tool_rotation(nearest_yaw(candidates, preferred + agent.rng.normal(0.0, 0.15)), tilt)


def _grasp_from_above(agent: Hand, color: str, preferred: float = PREFERRED_YAW) -> Iterator[np.ndarray]:
    block = agent.block(color)
    rotation = _grasp_rotation(agent, color, preferred)
    grasp = block.pos + (*agent.rng.normal(0.0, 0.002, 2), agent.rng.uniform(*GRASP_TCP_ABOVE_CENTER))
    grasp[2] = max(grasp[2], block.pos[2] - assets.BLOCK_HEIGHT / 2 + FINGERTIP_BELOW_TCP + 0.008)
    above = grasp + (*agent.rng.normal(0.0, 0.01, 2), agent.rng.uniform(*APPROACH_HEIGHT))
    yield from agent.move(above, rotation, OPEN)
    yield from agent.pause()
    yield from agent.move(grasp, drift=False, speed_range=CONTACT_SPEED_RANGE)
    yield from agent.grip(CLOSE)


def lift_block(agent: Hand, color: str, surface: str) -> Iterator[np.ndarray]:
    if surface == "slider":
        yield from _uncover(agent, color)
        yield from _grasp_in_cabinet(agent, color)
        up = agent.cmd.pos + (0.0, 0.0, agent.rng.uniform(*LIFT_HEIGHT[surface]))
        yield from agent.move(up, drift=False, speed_range=CONTACT_SPEED_RANGE)
        yield from agent.pause()
        out = agent.cmd.pos + (0.0, -CABINET_BACK_OFF - agent.rng.uniform(0.0, 0.05), 0.0)
        yield from agent.move(out, settle=False)
        return
    yield from _grasp_from_above(agent, color)
    up = agent.cmd.pos + (*agent.rng.normal(0.0, 0.01, 2), agent.rng.uniform(*LIFT_HEIGHT[surface]))
    yield from agent.move(up)


def _uncover(agent: Hand, color: str) -> Iterator[np.ndarray]:
    """Slide the door further off a shelf block that it half hides (CALVIN counts the block
    as reachable once the door is past its threshold), as far as the hand needs."""
    x = float(agent.block(color).pos[0])
    slack = CABINET_GRASP_CLEARANCE - CABINET_GRASP_SIDE
    door_lo, door_hi = agent.layout.door_x
    # The door spans door_x - slider: the hand reaches the block left of the door while
    # slider <= left_max, right of it while slider >= right_min.
    left_max, right_min = door_lo - slack - x, door_hi + slack - x
    slider = agent.env.scene_state().slider
    if slider <= left_max or slider >= right_min:
        return
    if x < (door_lo + door_hi) / 2 - slider:
        target = left_max - agent.rng.uniform(*UNCOVER_MARGIN)
    else:
        target = right_min + agent.rng.uniform(*UNCOVER_MARGIN)
    yield from _slide_door_to(
        agent, float(np.clip(target, JOINT_END_MARGIN, agent.layout.slide_upper - JOINT_END_MARGIN))
    )


def _grasp_in_cabinet(agent: Hand, color: str) -> Iterator[np.ndarray]:
    """Lean in straight from the front, fingers level along x, and close on the block's front
    part (the hand stays clear of the cabinet walls); closing squares and centres the block."""
    block = agent.block(color)
    turn = agent.rng.normal(0.0, CABINET_TURN_SIGMA)
    rotation = Rotation.from_euler("z", turn) * tool_rotation(PREFERRED_YAW, agent.rng.uniform(*CABINET_GRASP_TILT))
    heading = np.array([-np.sin(turn), np.cos(turn), 0.0])
    grasp = block.pos - agent.rng.uniform(*CABINET_GRASP_SHORT) * heading
    x = agent.cabinet_x(grasp[0] + agent.rng.normal(0.0, 0.002), CABINET_GRASP_CLEARANCE, near=block.pos[0])
    grasp[0] = np.clip(x, block.pos[0] - CABINET_GRASP_SIDE, block.pos[0] + CABINET_GRASP_SIDE)
    grasp[2] = block.pos[2] + agent.rng.uniform(*CABINET_GRASP_ABOVE)
    front = grasp - agent.rng.uniform(*CABINET_REACH) * heading + (0.0, 0.0, agent.rng.uniform(0.01, 0.03))
    # Lean over while high and in front of the cabinet, so the arm sweeps nothing on the desk.
    yield from agent.move(front + (0.0, -0.03, agent.rng.uniform(0.06, 0.1)), rotation, OPEN, settle=False)
    yield from agent.move(front)
    yield from agent.move(grasp, drift=False, speed_range=CONTACT_SPEED_RANGE)
    yield from agent.grip(CLOSE)


def rotate_block(agent: Hand, color: str, direction: str) -> Iterator[np.ndarray]:
    sign = 1.0 if direction == "left" else -1.0
    angle = sign * agent.rng.uniform(*ROTATE_ANGLE)
    # Grasp on the side that leaves the wrist room to turn.
    yield from _grasp_from_above(agent, color, preferred=PREFERRED_YAW - angle / 2)
    grasp = agent.cmd.pos.copy()
    yield from agent.move(
        grasp + (0.0, 0.0, agent.rng.uniform(0.01, 0.025)), drift=False, speed_range=CONTACT_SPEED_RANGE
    )
    turned = Rotation.from_euler("z", angle) * agent.cmd.rotation
    yield from agent.move(agent.cmd.pos, turned, drift=False)
    yield from agent.move(grasp + (0.0, 0.0, 0.002), drift=False, speed_range=CONTACT_SPEED_RANGE)
    yield from agent.grip(OPEN)
    yield from agent.retreat_up()


def _push_x(agent: Hand, color: str, dx: float) -> Iterator[np.ndarray]:
    """Push a table block along world x by `dx` with the closed fingers."""
    block = agent.block(color)
    half = agent.half_extent(color, float(block.euler[2]))
    side = -np.sign(dx)
    z = block.pos[2] - assets.BLOCK_HEIGHT / 2 + FINGERTIP_BELOW_TCP + agent.rng.uniform(0.008, 0.018)
    start = np.array(
        [block.pos[0] + side * (half[0] + PUSH_FINGER_START), block.pos[1] + agent.rng.normal(0.0, 0.006), z]
    )
    rotation = tool_rotation(PREFERRED_YAW + agent.rng.normal(0.0, 0.2))
    yield from agent.move(start + (0.0, 0.0, agent.rng.uniform(*APPROACH_HEIGHT)), rotation, CLOSE)
    yield from agent.move(start, drift=False, speed_range=CONTACT_SPEED_RANGE)
    yield from agent.pause()
    yield from agent.move(start + (dx, 0.0, 0.0), drift=False, speed_range=CONTACT_SPEED_RANGE)


def push_block(agent: Hand, color: str, direction: str) -> Iterator[np.ndarray]:
    block = agent.block(color)
    half = agent.half_extent(color, float(block.euler[2]))
    sign = 1.0 if direction == "right" else -1.0
    distance = min(agent.rng.uniform(*PUSH_DISTANCE), max(agent.push_room(color, direction), 0.0))
    yield from _push_x(agent, color, sign * (distance + half[0] + PUSH_FINGER_START - FINGER_HALF_THICKNESS))
    yield from agent.move(agent.cmd.pos - (sign * 0.02, 0.0, 0.0), drift=False, settle=False)
    yield from agent.retreat_up()


def move_slider(agent: Hand, direction: str) -> Iterator[np.ndarray]:
    slider = agent.env.scene_state().slider
    if direction == "left":
        target = min(agent.layout.slide_upper - JOINT_END_MARGIN, slider + agent.rng.uniform(*SLIDER_TARGET_MOVE))
    else:
        target = max(JOINT_END_MARGIN, slider - agent.rng.uniform(*SLIDER_TARGET_MOVE))
    yield from _slide_door_to(agent, target)


def _slide_door_to(agent: Hand, target: float) -> Iterator[np.ndarray]:
    """Push the door handle sideways with the closed fingers until the joint is at `target`,
    the tool leaning forward so that the hand stays clear of the door."""
    handle, size = agent.part_box(SLIDE_DOOR, pick=lambda box: box.center[1])
    slider = agent.env.scene_state().slider
    # The door moves toward -x as the joint grows (assets: axis (-1, 0, 0)).
    dx = slider - target
    side = -np.sign(dx)
    rotation = tool_rotation(PREFERRED_YAW + agent.rng.normal(0.0, 0.15), agent.rng.uniform(*SLIDER_PUSH_TILT))
    contact = np.array(
        [
            handle[0] + side * (size[0] / 2 + FINGER_HALF_THICKNESS + agent.rng.uniform(0.005, 0.015)),
            handle[1] - agent.rng.uniform(0.003, 0.008),  # short of the door: pressing it jams the slide
            handle[2] + agent.rng.uniform(-0.03, 0.0),
        ]
    )
    yield from agent.move(contact + (0.0, -0.06, agent.rng.uniform(0.0, 0.04)), rotation, CLOSE)
    yield from agent.move(contact, drift=False)
    yield from agent.move(contact + (dx + side * 0.01, 0.0, 0.0), drift=False, speed_range=CONTACT_SPEED_RANGE)
    yield from agent.move(agent.cmd.pos + (side * 0.02, -agent.rng.uniform(0.05, 0.09), 0.02), settle=False)


def approach_front(
    agent,
    pregrasp: np.ndarray,
    rotation: Rotation,
    back: float = 0.05,
    ahead: float = 0.05,
    gripper: float | None = OPEN,
) -> Iterator[np.ndarray]:
    """Cross to `pregrasp`'s x in front of it (at least `back` in front of the hand's y and
    `ahead` in front of the pregrasp's), turning to `rotation` and setting `gripper` (None:
    as it is) on the way, then come to it."""
    via = np.array([pregrasp[0], min(agent.cmd.pos[1] - back, pregrasp[1] - ahead), max(pregrasp[2], agent.cmd.pos[2])])
    yield from agent.move(via, rotation, gripper, settle=False)
    yield from agent.move(pregrasp)


def move_drawer(agent: Hand, direction: str) -> Iterator[np.ndarray]:
    return _open_drawer(agent) if direction == "open" else _close_drawer(agent)


def _open_drawer(agent: Hand) -> Iterator[np.ndarray]:
    """Grasp the handle from the front, fingers closing vertically, and pull."""
    handle, size = agent.part_box(DRAWER, pick=lambda box: box.center[1])
    drawer = agent.env.scene_state().drawer
    target = min(assets.DRAWER_UPPER - JOINT_END_MARGIN, drawer + agent.rng.uniform(*DRAWER_TARGET_MOVE))
    up = agent.rng.choice([-1.0, 1.0])
    rotation = forward_rotation((0.0, 0.0, up)) * Rotation.from_euler("z", agent.rng.normal(0.0, 0.05))
    front_y = handle[1] - size[1] / 2
    x = handle[0] + agent.rng.uniform(-0.03, 0.03)
    grasp = np.array([x, front_y + agent.rng.uniform(*DRAWER_GRASP_DEPTH), handle[2]])
    yield from approach_front(agent, grasp - (0.0, agent.rng.uniform(0.06, 0.1), 0.0), rotation)
    yield from agent.move(grasp, drift=False, speed_range=CONTACT_SPEED_RANGE)
    yield from agent.grip(CLOSE)
    # The drawer opens toward -y (assets: axis (0, -1, 0)).
    yield from agent.move(grasp - (0.0, target - drawer, 0.0), drift=False, speed_range=CONTACT_SPEED_RANGE)
    yield from agent.grip(OPEN)
    yield from agent.move(agent.cmd.pos - (0.0, agent.rng.uniform(0.04, 0.07), -0.02), settle=False)


def _close_drawer(agent: Hand) -> Iterator[np.ndarray]:
    """Push the drawer's front panel, above the handle, with the closed fingers."""
    panel, size = agent.part_box(DRAWER, pick=lambda box: abs(box.center[1] + assets.DESK_HALF_Y + 0.01))
    x = panel[0] + agent.rng.uniform(-0.1, 0.1)
    top = panel[2] + size[2] / 2
    z = top + FINGERTIP_BELOW_TCP - agent.rng.uniform(0.012, 0.02)
    front = panel[1] - size[1] / 2 - 0.03
    rotation = tool_rotation(PREFERRED_YAW + agent.rng.normal(0.0, 0.2))
    yield from agent.move((x, front - 0.02, z + agent.rng.uniform(*APPROACH_HEIGHT)), rotation, CLOSE)
    yield from agent.move((x, front, z), drift=False)
    closed_front = -assets.DESK_HALF_Y - size[1] - 0.008
    yield from agent.move(
        (x, closed_front + agent.rng.uniform(0.0, 0.004), z), drift=False, speed_range=CONTACT_SPEED_RANGE
    )
    yield from agent.move(agent.cmd.pos - (0.0, agent.rng.uniform(0.03, 0.06), 0.0), settle=False)
    yield from agent.retreat_up()


def toggle_light(agent: Hand, light: str, on: bool) -> Iterator[np.ndarray]:
    """The bulb follows the switch; the LED toggles at each press of the button."""
    return _switch(agent, on=on) if light == "lightbulb" else _press_button(agent)


def _press_button(agent: Hand) -> Iterator[np.ndarray]:
    x, y = agent.layout.button_xy
    point = np.array([x, y, assets.BUTTON_TOP_Z + FINGERTIP_BELOW_TCP]) + (*agent.rng.normal(0.0, 0.006, 2), 0.0)
    rotation = tool_rotation(PREFERRED_YAW + agent.rng.normal(0.0, 0.3))
    yield from agent.move(point + (0.0, 0.0, agent.rng.uniform(*APPROACH_HEIGHT)), rotation, CLOSE)
    yield from agent.move(point + (0.0, 0.0, 0.005), drift=False)
    pressed = point - (0.0, 0.0, assets.BUTTON_UPPER * agent.rng.uniform(0.8, 1.0))
    yield from agent.move(pressed, drift=False, speed_range=CONTACT_SPEED_RANGE)
    yield from agent.pause(2, 5)
    yield from agent.retreat_up()


def _switch(agent: Hand, on: bool) -> Iterator[np.ndarray]:
    """Grip the switch by its two ends, the tool pointing into the rail, and slide it."""
    switch, _ = agent.part_box(SWITCH, pick=lambda box: 0.0)
    q = agent.env.scene_state().switch
    move = agent.rng.uniform(*SWITCH_TARGET_MOVE)
    target = min(assets.SWITCH_UPPER, q + move) if on else max(0.0, q - move)
    # The rail's normal, toward the rail: perpendicular to the switch axis (0, 0.5, 0.866).
    _, ay, az = assets.SWITCH_AXIS
    tilt = float(np.arctan2(az, ay))  # tool z = (0, sin tilt, -cos tilt) = (0, az, -ay)
    rotation = agent.nearer_grip(
        tool_rotation(SWITCH_YAW + agent.rng.normal(0.0, 0.04), tilt + agent.rng.normal(0.0, 0.04))
    )
    normal = np.array([0.0, az, -ay])
    depth = agent.rng.uniform(*SWITCH_GRIP_DEPTH)
    grasp = switch + (depth - FINGERTIP_BELOW_TCP) * normal + (agent.rng.normal(0.0, 0.002), 0.0, 0.0)
    pregrasp = grasp - 0.06 * normal + (0.0, 0.0, agent.rng.uniform(0.0, 0.03))
    # The straight line from the left half of the desk runs the fingers into the cabinet's right end.
    yield from approach_front(agent, pregrasp, rotation, back=0.0, ahead=0.04)
    yield from agent.move(grasp, drift=False, speed_range=CONTACT_SPEED_RANGE)
    yield from agent.grip(CLOSE)
    moved = grasp + (target - q) * np.asarray(assets.SWITCH_AXIS)
    yield from agent.move(moved, drift=False, speed_range=CONTACT_SPEED_RANGE)
    yield from agent.grip(OPEN)
    yield from agent.move(agent.cmd.pos - agent.rng.uniform(0.05, 0.08) * normal, settle=False)


def _release_at(agent: Hand, block_center: np.ndarray, color: str) -> Iterator[np.ndarray]:
    """Carry the held block so its centre reaches `block_center`, then let go and back off."""
    offset = agent.held_offset(color)
    target = np.asarray(block_center) - offset
    yield from agent.move(target + (0.0, 0.0, agent.rng.uniform(*APPROACH_HEIGHT)))
    yield from agent.move(target, drift=False, speed_range=CONTACT_SPEED_RANGE)
    yield from agent.grip(OPEN)
    yield from agent.retreat_up()


def place_block(agent: Hand, surface: str) -> Iterator[np.ndarray]:
    return _place_in_slider(agent) if surface == "slider" else _place_in_drawer(agent)


def _place_in_drawer(agent: Hand) -> Iterator[np.ndarray]:
    color = agent.held_color()
    if color is None:
        return
    drawer = agent.env.scene_state().drawer
    x = agent.layout.drawer_x + agent.rng.uniform(-0.1, 0.1)
    # The part of the drawer in front of the desk top: y in [-0.181 - drawer, -0.181].
    y = -assets.DESK_HALF_Y - drawer * agent.rng.uniform(0.35, 0.6)
    z = assets.DRAWER_FLOOR_TOP_Z + assets.BLOCK_HEIGHT / 2 + agent.rng.uniform(0.01, 0.03)
    yield from agent.move(agent.cmd.pos + (0.0, 0.0, 0.04))
    yield from _release_at(agent, (x, y, z), color)


def _place_in_slider(agent: Hand) -> Iterator[np.ndarray]:
    color = agent.held_color()
    if color is None:
        return
    lo, hi = agent.cabinet_opening()
    x = agent.cabinet_x(agent.rng.uniform(lo, hi), CABINET_PLACE_CLEARANCE)
    y = 0.09 + agent.rng.normal(0.0, 0.008)
    z = assets.SHELF_TOP_Z + assets.BLOCK_HEIGHT / 2 + agent.rng.uniform(0.008, 0.015)
    offset = agent.held_offset(color)
    tilt = agent.rng.uniform(*CABINET_PLACE_TILT)
    rotation = tool_rotation(tool_yaw(agent.cmd.rotation), tilt)
    target = np.array([x, y, z]) - offset
    front = target + (0.0, -CABINET_BACK_OFF - agent.rng.uniform(0.0, 0.04), agent.rng.uniform(0.02, 0.05))
    # Cross well in front of the door: the leaning hand carries the block ahead of the tool,
    # and along the door's face it caught the handle and dragged the door along.
    yield from approach_front(agent, front, rotation, back=0.0, ahead=CABINET_CROSS_AHEAD, gripper=None)
    offset = agent.held_offset(color)
    target = np.array([x, y, z]) - offset
    yield from agent.move(target, drift=False, speed_range=CONTACT_SPEED_RANGE)
    yield from agent.grip(OPEN)
    yield from agent.move(agent.cmd.pos + (0.0, -CABINET_BACK_OFF - 0.03, 0.01), settle=False)


def stack_block(agent: Hand) -> Iterator[np.ndarray]:
    color = agent.held_color()
    if color is None:
        return
    state = agent.env.scene_state()
    bottoms = [c for c in BLOCK_COLORS if c != color and scene_states.block_place(state, c, agent.env.scene) == "table"]
    if not bottoms:
        return
    bottom = state.blocks[bottoms[int(agent.rng.integers(len(bottoms)))]]
    yield from agent.move(agent.cmd.pos + (0.0, 0.0, 0.05))
    # Turn the held block onto the bottom block's yaw (modulo half a turn).
    held_yaw = float(agent.block(color).euler[2])
    turn = wrap_to_pi(float(bottom.euler[2]) - held_yaw)
    turn = turn - np.pi * np.round(turn / np.pi)
    rotation = Rotation.from_euler("z", turn) * agent.cmd.rotation
    yield from agent.move(agent.cmd.pos, rotation)
    center = bottom.pos + (*agent.rng.normal(0.0, 0.003, 2), assets.BLOCK_HEIGHT + agent.rng.uniform(0.004, 0.01))
    yield from _release_at(agent, center, color)


def unstack_block(agent: Hand) -> Iterator[np.ndarray]:
    color = agent.unstack_color()
    if color is None:
        return
    yield from _grasp_from_above(agent, color)
    yield from agent.move(agent.cmd.pos + (0.0, 0.0, agent.rng.uniform(0.06, 0.1)), drift=False)
    others = [b.pos for c, b in agent.env.scene_state().blocks.items() if c != color]
    spot = agent.free_table_spot(others)
    z = assets.DESK_TOP_Z + assets.BLOCK_HEIGHT / 2 + agent.rng.uniform(0.004, 0.01)
    yield from _release_at(agent, (*spot, z), color)


def push_into_drawer(agent: Hand) -> Iterator[np.ndarray]:
    state = agent.env.scene_state()
    table = [c for c in BLOCK_COLORS if state.blocks[c].contacts == {DESK}]
    if not table:
        return
    color = table[0]
    block = agent.block(color)
    half = agent.half_extent(color, float(block.euler[2]))
    # First bring the block in front of the drawer if it lies beside it.
    lo = agent.layout.drawer_x - assets.DRAWER_WIDTH / 2 + half[0] + 0.04
    hi = agent.layout.drawer_x + assets.DRAWER_WIDTH / 2 - half[0] - 0.04
    if not lo <= block.pos[0] <= hi:
        goal = agent.rng.uniform(lo, hi)
        yield from _push_x(agent, color, goal - block.pos[0])
        yield from agent.retreat_up()
        block = agent.block(color)
        half = agent.half_extent(color, float(block.euler[2]))
    z = block.pos[2] - assets.BLOCK_HEIGHT / 2 + FINGERTIP_BELOW_TCP + agent.rng.uniform(0.008, 0.018)
    start = np.array([block.pos[0] + agent.rng.normal(0.0, 0.003), block.pos[1] + half[1] + 0.03, z])
    # Leaning forward keeps the hand off the sliding door's handle behind the block.
    rotation = tool_rotation(PREFERRED_YAW + agent.rng.normal(0.0, 0.2), agent.rng.uniform(*PUSH_IN_TILT))
    yield from agent.move(start + (0.0, 0.0, agent.rng.uniform(*APPROACH_HEIGHT)), rotation, CLOSE)
    yield from agent.move(start, drift=False)
    edge = -assets.DESK_HALF_Y - agent.rng.uniform(0.02, 0.04)
    yield from agent.move((start[0], edge, z), drift=False, speed_range=CONTACT_SPEED_RANGE, settle=False)
    yield from agent.move(agent.cmd.pos + (0.0, 0.05, 0.1), settle=False)


# One plan per task family (`protocol.task_specs`), called with the agent and the task's arguments.
FAMILY_PLANS: dict[str, Callable[..., Iterator[np.ndarray]]] = {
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
