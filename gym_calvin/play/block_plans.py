"""Plans for the blocks: lift, rotate, push, place, stack, unstack and push into the drawer, on the play
agent's motion primitives; `plans.FAMILY_PLANS` maps task families to them."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
from scipy.spatial.transform import Rotation

from gym_calvin.play.fixture_plans import approach_front, slide_door_to
from gym_calvin.play.motion import APPROACH_HEIGHT, CLOSE, CONTACT_SPEED_RANGE, OPEN, Hand
from gym_calvin.play.scene_queries import (
    FINGER_HALF_THICKNESS,
    FINGERTIP_BELOW_TCP,
    JOINT_END_MARGIN,
    PREFERRED_YAW,
    PUSH_FINGER_START,
    grasp_yaws,
    nearest_yaw,
    tool_rotation,
    tool_yaw,
)
from gym_calvin.protocol import scene_states
from gym_calvin.sim import assets
from gym_calvin.sim.robot import wrap_to_pi
from gym_calvin.sim.state import BLOCK_COLORS, DESK, SLIDE_DOOR

# Our design unless marked otherwise: distances in metres, steps at CALVIN's 30 Hz.
# Tool x this far inside the cabinet opening: the hand, about 0.2 m wide along the finger axis,
# reaches the front faces of the walls and of the door when it leans in (at 0.085 it shoved a
# half-open door and caught the right wall, seen in play). Grasping leans in less far than placing,
# which lowers the held block from above.
CABINET_GRASP_CLEARANCE = 0.1
CABINET_PLACE_CLEARANCE = 0.115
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
PUSH_IN_TILT = (0.3, 0.45)  # rad the tool leans forward while pushing a block off the desk's front edge
PUSH_DISTANCE = (0.13, 0.16)
ROTATE_ANGLE = (np.radians(72), np.radians(105))  # past CALVIN's 60 degrees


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
    door_lo, door_hi = agent.geometry.door_x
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
    yield from slide_door_to(
        agent, float(np.clip(target, JOINT_END_MARGIN, agent.geometry.upper[SLIDE_DOOR] - JOINT_END_MARGIN))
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
    x = agent.geometry.drawer_x + agent.rng.uniform(-0.1, 0.1)
    # The part of the drawer in front of the desk top.
    y = agent.geometry.desk_front_y - drawer * agent.rng.uniform(0.35, 0.6)
    z = agent.geometry.drawer_floor_top_z + assets.BLOCK_HEIGHT / 2 + agent.rng.uniform(0.01, 0.03)
    yield from agent.move(agent.cmd.pos + (0.0, 0.0, 0.04))
    yield from _release_at(agent, (x, y, z), color)


def _place_in_slider(agent: Hand) -> Iterator[np.ndarray]:
    color = agent.held_color()
    if color is None:
        return
    lo, hi = agent.cabinet_opening()
    x = agent.cabinet_x(agent.rng.uniform(lo, hi), CABINET_PLACE_CLEARANCE)
    y = 0.09 + agent.rng.normal(0.0, 0.008)
    z = agent.geometry.shelf_top_z + assets.BLOCK_HEIGHT / 2 + agent.rng.uniform(0.008, 0.015)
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
    z = agent.geometry.desk_top_z + assets.BLOCK_HEIGHT / 2 + agent.rng.uniform(0.004, 0.01)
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
    lo = agent.geometry.drawer_x - agent.geometry.drawer_width / 2 + half[0] + 0.04
    hi = agent.geometry.drawer_x + agent.geometry.drawer_width / 2 - half[0] - 0.04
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
    edge = agent.geometry.desk_front_y - agent.rng.uniform(0.02, 0.04)
    yield from agent.move((start[0], edge, z), drift=False, speed_range=CONTACT_SPEED_RANGE, settle=False)
    yield from agent.move(agent.cmd.pos + (0.0, 0.05, 0.1), settle=False)
