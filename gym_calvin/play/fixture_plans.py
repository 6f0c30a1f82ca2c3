"""Plans for the desk's moving parts: the sliding door, the drawer, the button (LED) and the switch
(lightbulb), on the play agent's motion primitives; `plans.FAMILY_PLANS` maps task families to them."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
from scipy.spatial.transform import Rotation

from gym_calvin.play.motion import APPROACH_HEIGHT, CLOSE, CONTACT_SPEED_RANGE, OPEN, Hand
from gym_calvin.play.scene_queries import (
    FINGER_HALF_THICKNESS,
    FINGERTIP_BELOW_TCP,
    JOINT_END_MARGIN,
    PREFERRED_YAW,
    forward_rotation,
    tool_rotation,
)
from gym_calvin.sim.state import BUTTON, DRAWER, SLIDE_DOOR, SWITCH

# Our design unless marked otherwise: distances in metres, steps at CALVIN's 30 Hz.
SLIDER_PUSH_TILT = (0.4, 0.6)  # rad the tool leans forward while pushing the door handle
DRAWER_GRASP_SHORT = (0.0, 0.006)  # the tool-centre point closes this far short of the handle's front face
SWITCH_YAW = 0.0  # fingers close along the switch's axis (or at SWITCH_YAW + pi: the hand is symmetric)
SWITCH_GRIP_DEPTH = (0.0, 0.006)  # fingertips this far past the switch's centre plane, short of the rail
# calvin_env's robot (IK clipped to its soft limits) cannot reach the grip pointing along the rail's
# normal at the desk's left end (the switch of scenes B and C): its tool leans this share of that.
SWITCH_TILT_SHARE_LAGGING = 0.8
# CALVIN task thresholds the plans aim past (tasks.py).
SLIDER_TARGET_MOVE = (0.19, 0.26)
DRAWER_TARGET_MOVE = (0.15, 0.2)
SWITCH_TARGET_MOVE = (0.07, 0.085)


def move_slider(agent: Hand, direction: str) -> Iterator[np.ndarray]:
    slider = agent.env.scene_state().slider
    if direction == "left":
        target = min(
            agent.geometry.upper[SLIDE_DOOR] - JOINT_END_MARGIN, slider + agent.rng.uniform(*SLIDER_TARGET_MOVE)
        )
    else:
        target = max(JOINT_END_MARGIN, slider - agent.rng.uniform(*SLIDER_TARGET_MOVE))
    yield from slide_door_to(agent, target)


def slide_door_to(agent: Hand, target: float) -> Iterator[np.ndarray]:
    """Push the door handle sideways with the closed fingers until the joint is at `target`,
    the tool leaning forward so that the hand stays clear of the door."""
    handle, size = agent.part_box(SLIDE_DOOR, agent.geometry.door_handle)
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
    # calvin_env's robot follows a turning hand slowly: a hand carrying a block (gripper None) that went
    # on before reaching the crossing would cut the corner over the desk's front edge.
    yield from agent.move(via, rotation, gripper, settle=gripper is None and agent.robot_lags)
    yield from agent.move(pregrasp)


def move_drawer(agent: Hand, direction: str) -> Iterator[np.ndarray]:
    return _open_drawer(agent) if direction == "open" else _close_drawer(agent)


def _open_drawer(agent: Hand) -> Iterator[np.ndarray]:
    """Grasp the handle from the front, fingers closing vertically, and pull."""
    handle, size = agent.part_box(DRAWER, agent.geometry.drawer_handle)
    drawer = agent.env.scene_state().drawer
    target = min(agent.geometry.upper[DRAWER] - JOINT_END_MARGIN, drawer + agent.rng.uniform(*DRAWER_TARGET_MOVE))
    up = agent.rng.choice([-1.0, 1.0])
    rotation = forward_rotation((0.0, 0.0, up)) * Rotation.from_euler("z", agent.rng.normal(0.0, 0.05))
    front_y = handle[1] - size[1] / 2
    x = handle[0] + agent.rng.uniform(-0.03, 0.03)
    grasp = np.array([x, front_y - agent.rng.uniform(*DRAWER_GRASP_SHORT), handle[2]])
    yield from approach_front(agent, grasp - (0.0, agent.rng.uniform(0.06, 0.1), 0.0), rotation)
    yield from agent.move(grasp, drift=False, speed_range=CONTACT_SPEED_RANGE)
    yield from agent.grip(CLOSE)
    # The drawer opens toward -y (assets: axis (0, -1, 0)).
    yield from agent.move(grasp - (0.0, target - drawer, 0.0), drift=False, speed_range=CONTACT_SPEED_RANGE)
    yield from agent.grip(OPEN)
    yield from agent.move(agent.cmd.pos - (0.0, agent.rng.uniform(0.04, 0.07), -0.02), settle=False)


def _close_drawer(agent: Hand) -> Iterator[np.ndarray]:
    """Push the drawer's front panel, above the handle, with the closed fingers."""
    panel, size = agent.part_box(DRAWER, agent.geometry.drawer_panel)
    x = panel[0] + agent.rng.uniform(-0.1, 0.1)
    top = panel[2] + size[2] / 2
    z = top + FINGERTIP_BELOW_TCP - agent.rng.uniform(0.012, 0.02)
    front = panel[1] - size[1] / 2 - 0.03
    rotation = tool_rotation(PREFERRED_YAW + agent.rng.normal(0.0, 0.2))
    yield from agent.move((x, front - 0.02, z + agent.rng.uniform(*APPROACH_HEIGHT)), rotation, CLOSE)
    yield from agent.move((x, front, z), drift=False)
    closed_front = agent.geometry.desk_front_y - size[1] - 0.008
    yield from agent.move(
        (x, closed_front + agent.rng.uniform(0.0, 0.004), z), drift=False, speed_range=CONTACT_SPEED_RANGE
    )
    yield from agent.move(agent.cmd.pos - (0.0, agent.rng.uniform(0.03, 0.06), 0.0), settle=False)
    yield from agent.retreat_up()


def toggle_light(agent: Hand, light: str, on: bool) -> Iterator[np.ndarray]:
    """The bulb follows the switch; the LED toggles at each press of the button."""
    return _switch(agent, on=on) if light == "lightbulb" else _press_button(agent)


def _press_button(agent: Hand) -> Iterator[np.ndarray]:
    x, y = agent.geometry.button_xy
    point = np.array([x, y, agent.geometry.button_top_z + FINGERTIP_BELOW_TCP]) + (
        *agent.rng.normal(0.0, 0.006, 2),
        0.0,
    )
    rotation = tool_rotation(PREFERRED_YAW + agent.rng.normal(0.0, 0.3))
    yield from agent.move(point + (0.0, 0.0, agent.rng.uniform(*APPROACH_HEIGHT)), rotation, CLOSE)
    yield from agent.move(point + (0.0, 0.0, 0.005), drift=False)
    pressed = point - (0.0, 0.0, agent.geometry.upper[BUTTON] * agent.rng.uniform(0.8, 1.0))
    yield from agent.move(pressed, drift=False, speed_range=CONTACT_SPEED_RANGE)
    yield from agent.pause(2, 5)
    yield from agent.retreat_up()


def _switch(agent: Hand, on: bool) -> Iterator[np.ndarray]:
    """Grip the switch by its two ends, the tool pointing into the rail, and slide it."""
    switch = agent.part_point(SWITCH, agent.geometry.switch_center)
    q = agent.env.scene_state().switch
    move = agent.rng.uniform(*SWITCH_TARGET_MOVE)
    target = min(agent.geometry.upper[SWITCH], q + move) if on else max(0.0, q - move)
    # The rail's normal, toward the rail: perpendicular to the switch axis (0, 0.5, 0.866).
    _, ay, az = agent.geometry.axes[SWITCH]
    tilt = float(np.arctan2(az, ay))  # tool z = (0, sin tilt, -cos tilt) = (0, az, -ay)
    tilt_share = SWITCH_TILT_SHARE_LAGGING if agent.robot_lags else 1.0
    rotation = agent.nearer_grip(
        tool_rotation(SWITCH_YAW + agent.rng.normal(0.0, 0.04), tilt * tilt_share + agent.rng.normal(0.0, 0.04))
    )
    normal = np.array([0.0, az, -ay])
    depth = agent.rng.uniform(*SWITCH_GRIP_DEPTH)
    grasp = switch + (depth - FINGERTIP_BELOW_TCP) * normal + (agent.rng.normal(0.0, 0.002), 0.0, 0.0)
    pregrasp = grasp - 0.06 * normal + (0.0, 0.0, agent.rng.uniform(0.0, 0.03))
    # The straight line from the left half of the desk runs the fingers into the cabinet's right end.
    yield from approach_front(agent, pregrasp, rotation, back=0.0, ahead=0.04)
    yield from agent.move(grasp, drift=False, speed_range=CONTACT_SPEED_RANGE)
    yield from agent.grip(CLOSE)
    moved = grasp + (target - q) * agent.geometry.axes[SWITCH]
    yield from agent.move(moved, drift=False, speed_range=CONTACT_SPEED_RANGE)
    yield from agent.grip(OPEN)
    yield from agent.move(agent.cmd.pos - agent.rng.uniform(0.05, 0.08) * normal, settle=False)
