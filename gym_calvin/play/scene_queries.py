"""What the scripted play agent reads off the env's true state, and the tool geometry it plans with.

The agent reads block poses, joint values and the desk's geometry (`gym_calvin.sim.desk_geometry`:
the figures our desk is built from, or those measured on CALVIN's loaded table) from the env;
`SceneQueries` answers the questions its plans ask (where a block is and how big, how far it can be
pushed, how far a joint can still move, which grasps are clear of other blocks), and the `can_*`
functions say, per task family, whether the scene allows a task that the symbolic state does.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from scipy.spatial.transform import Rotation

from gym_calvin.env import CalvinEnv
from gym_calvin.protocol import scene_states
from gym_calvin.protocol.tasks import DRAWER_MIN_MOVE, SLIDER_MIN_MOVE
from gym_calvin.sim import assets
from gym_calvin.sim.desk_geometry import PartBox
from gym_calvin.sim.robot import wrap_to_pi
from gym_calvin.sim.state import BLOCK_COLORS, BLOCK_PARTS, DRAWER, SLIDE_DOOR, SWITCH

# Our design unless marked otherwise: distances in metres, steps at CALVIN's 30 Hz.
FINGER_HALF_THICKNESS = 0.012  # closed fingers, half their extent along the finger axis
FINGERTIP_BELOW_TCP = 0.018  # the finger pads end this far beyond the tool-centre point (robot.py)
PREFERRED_YAW = np.pi / 2  # the neutral tool yaw: fingers close along world x
DESK_MARGIN = 0.02  # keep pushed blocks this far inside the desk edge
# Table blocks right of this x are out of the arm's reach for pushes: the fingers cannot get behind them.
REACH_X = 0.345
PUSH_CLEARANCE = 0.01  # pushed blocks stop this far short of another block or the button
PUSH_MIN_ROOM = 0.11  # a push needs this much room: CALVIN's 0.1 m and a margin
PUSH_FINGER_START = 0.03  # the closed fingers come down this far behind the pushed block's face
STACK_CABINET_CLEARANCE = 0.045  # stacks are taken apart only this far in front of the cabinet's door
# Open fingers reach this far from the grasp centre along the finger axis (pad at 0.04, finger
# body and a margin), and this far across it: a block there is in the way of a grasp from above.
FINGER_REACH = 0.065
FINGER_HALF_WIDTH = 0.015
# The sliding door is moved, and the drawer pulled open, to at most within this of their limits
# (the drawer is pushed fully shut); a move needs CALVIN's threshold plus JOINT_MARGIN of travel
# (a drawer left at 0.11 by a bump can be neither opened nor closed by 0.12).
JOINT_END_MARGIN = 0.005
JOINT_MARGIN = 0.01


def tool_rotation(yaw: float, tilt: float = 0.0) -> Rotation:
    """Tool pointing down with the fingers closing along (sin yaw, -cos yaw, 0), then leaned by
    `tilt` about world x so that it points forward (+y) and down."""
    return Rotation.from_euler("x", tilt) * Rotation.from_euler("z", yaw) * Rotation.from_euler("x", np.pi)


def forward_rotation(finger_axis: np.ndarray) -> Rotation:
    """Tool pointing horizontally at world +y, fingers closing along `finger_axis` (unit, _|_ y)."""
    z = np.array([0.0, 1.0, 0.0])
    y = np.asarray(finger_axis, dtype=float)
    return Rotation.from_matrix(np.stack([np.cross(y, z), y, z], axis=1))


def tool_yaw(rotation: Rotation) -> float:
    """The yaw of `tool_rotation` that has the same finger axis as `rotation`."""
    finger = rotation.as_matrix()[:, 1]
    return float(np.arctan2(finger[0], -finger[1]))


def grasp_yaws(block_yaw: float, cube: bool) -> np.ndarray:
    """Tool yaws that close the fingers across a block's 4 cm side (any side for a cube)."""
    step = np.pi / 2 if cube else np.pi
    return wrap_to_pi(block_yaw + step * np.arange(round(2 * np.pi / step)))


def nearest_yaw(candidates: np.ndarray, preferred: float) -> float:
    return float(candidates[np.argmin(np.abs(wrap_to_pi(candidates - preferred)))])


class SceneQueries:
    """What the play agent reads off the env's true state: blocks, desk parts, room to push, joint travel,
    clear grasps. Holds the env, the random generator the agent draws from, the scene's layout (block
    sizes, sampling surfaces) and the desk's geometry."""

    def __init__(self, env: CalvinEnv, rng: np.random.Generator):
        self.env = env
        self.rng = rng
        self.layout = env.tabletop.layout
        self.geometry = env.tabletop.geometry
        # Plans that need the hand at a waypoint wait for it there with a robot that lags a turning path.
        self.robot_lags = env.robot.lags_turning_paths

    def block(self, color: str):
        return self.env.scene_state().blocks[color]

    def block_size(self, color: str) -> tuple[float, float, float]:
        return assets.BLOCK_SIZES[self.layout.block_sizes[color]]

    def is_cube(self, color: str) -> bool:
        size = self.block_size(color)
        return size[0] == size[1]

    def half_extent(self, color: str, yaw: float) -> np.ndarray:
        """Half extent in world x and y of a flat block with this yaw."""
        lx, ly, _ = self.block_size(color)
        c, s = abs(np.cos(yaw)), abs(np.sin(yaw))
        return 0.5 * np.array([lx * c + ly * s, lx * s + ly * c])

    def part_box(self, part: str, box: PartBox) -> tuple[np.ndarray, np.ndarray]:
        """Centre and size of a box of a moving desk part (`self.geometry`) at the part's joint value."""
        return self.geometry.moved(part, box, self._joint_value(part))

    def part_point(self, part: str, point: np.ndarray) -> np.ndarray:
        """A point of a moving desk part at joint value 0, moved to the part's joint value."""
        return self.geometry.moved_point(part, point, self._joint_value(part))

    def _joint_value(self, part: str) -> float:
        state = self.env.scene_state()
        return {SLIDE_DOOR: state.slider, DRAWER: state.drawer, SWITCH: state.switch}[part]

    def held_color(self) -> str | None:
        state = self.env.scene_state()
        held = [c for c in BLOCK_COLORS if scene_states.block_place(state, c, self.env.scene) == "grasped"]
        return held[0] if held else None

    def push_room(self, color: str, direction: str) -> float:
        """How far a table block can be pushed along x before it nears the desk's edge, the end of
        the arm's reach, another block or the button; 0 for a block already out of reach or with
        another block where the fingers would come down behind it."""
        state = self.env.scene_state()
        block = state.blocks[color]
        half = self.half_extent(color, float(block.euler[2]))
        sign = 1.0 if direction == "right" else -1.0
        if block.pos[0] > REACH_X:
            return 0.0
        end = (
            min(self.geometry.desk_half_x - DESK_MARGIN - half[0], REACH_X)
            if sign > 0
            else (-self.geometry.desk_half_x + DESK_MARGIN + half[0])
        )
        room = sign * (end - block.pos[0])
        button = self.geometry.button_footprint / 2
        obstacles = [(np.asarray(self.geometry.button_xy), np.array([button, button]))]
        obstacles += [
            (other.pos[:2], self.half_extent(c, float(other.euler[2])))
            for c, other in state.blocks.items()
            if c != color and abs(other.pos[2] - block.pos[2]) < assets.BLOCK_HEIGHT
        ]
        for center, extent in obstacles:
            ahead = sign * (center[0] - block.pos[0])
            if abs(center[1] - block.pos[1]) >= half[1] + extent[1] + PUSH_CLEARANCE:
                continue
            if ahead > 0:
                room = min(room, ahead - half[0] - extent[0] - PUSH_CLEARANCE)
            elif -ahead - extent[0] < half[0] + PUSH_FINGER_START + FINGER_HALF_THICKNESS + PUSH_CLEARANCE:
                return 0.0
        return float(room)

    def joint_travel(self, task: str) -> float:
        """How far the agent can move the drawer or the sliding door the way `task` asks."""
        state = self.env.scene_state()
        if task == "open_drawer":
            return self.geometry.upper[DRAWER] - JOINT_END_MARGIN - state.drawer
        if task == "close_drawer":
            return state.drawer
        if task == "move_slider_left":
            return self.geometry.upper[SLIDE_DOOR] - JOINT_END_MARGIN - state.slider
        return state.slider - JOINT_END_MARGIN

    def clear_grasp_yaws(self, color: str) -> np.ndarray:
        """The grasp yaws (`grasp_yaws`) whose open fingers, lowered onto the block, meet no
        other block lying at its height."""
        state = self.env.scene_state()
        block = state.blocks[color]
        yaws = grasp_yaws(float(block.euler[2]), self.is_cube(color))
        clear = np.ones(len(yaws), dtype=bool)
        for other_color, other in state.blocks.items():
            if other_color == color or abs(other.pos[2] - block.pos[2]) > assets.BLOCK_HEIGHT / 2:
                continue
            lx, ly, _ = self.block_size(other_color)
            for i, yaw in enumerate(yaws):
                across, along = np.array([np.cos(yaw), np.sin(yaw)]), np.array([np.sin(yaw), -np.cos(yaw)])
                offset = other.pos[:2] - block.pos[:2]
                phi = float(other.euler[2]) - yaw
                # The other block's half extents along the finger axis and across it.
                half_along = 0.5 * (lx * abs(np.sin(phi)) + ly * abs(np.cos(phi)))
                half_across = 0.5 * (lx * abs(np.cos(phi)) + ly * abs(np.sin(phi)))
                if (
                    abs(offset @ along) - half_along < FINGER_REACH
                    and abs(offset @ across) - half_across < FINGER_HALF_WIDTH
                ):
                    clear[i] = False
        return yaws[clear]

    def cabinet_opening(self, near: float | None = None) -> tuple[float, float]:
        """The x-span of the cabinet that the sliding door leaves open: on the side of the door
        that x `near` lies on, or the wider side."""
        shelf_lo, shelf_hi = self.geometry.shelf_x
        door_lo, door_hi = np.asarray(self.geometry.door_x) - self.env.scene_state().slider
        if near is None:
            left = door_lo - shelf_lo > shelf_hi - door_hi
        else:
            left = near < (door_lo + door_hi) / 2
        return (shelf_lo, door_lo) if left else (door_hi, shelf_hi)

    def cabinet_x(self, x: float, clearance: float, near: float | None = None) -> float:
        """The nearest tool x at least `clearance` inside the open part of the cabinet."""
        lo, hi = self.cabinet_opening(near)
        return float(np.clip(x, lo + clearance, max(lo + clearance, hi - clearance)))

    def free_table_spot(self, avoid: list[np.ndarray]) -> np.ndarray:
        (x0, x1), (y0, y1) = self.layout.surfaces["table"]
        for _ in range(100):
            spot = np.array([self.rng.uniform(x0, x1), self.rng.uniform(y0, y1)])
            if all(np.linalg.norm(spot - a[:2]) > 0.1 for a in avoid):
                return spot
        return spot

    def unstack_color(self) -> str | None:
        """The top block of a stack the agent can take off: one touching blocks only (CALVIN's
        unstack oracle needs that: a top block also against the button does not count), within
        REACH_X as for pushes and rotations, and STACK_CABINET_CLEARANCE in front of the cabinet's
        door (the hand comes down from above)."""
        state = self.env.scene_state()
        for color in BLOCK_COLORS:
            block = state.blocks[color]
            if (
                scene_states.block_place(state, color, self.env.scene) == "stacked_top"
                and block.contacts <= set(BLOCK_PARTS)
                and block.pos[0] <= REACH_X
                and block.pos[1] < self.geometry.door_front_y - STACK_CABINET_CLEARANCE
            ):
                return color
        return None

    def held_offset(self, color: str) -> np.ndarray:
        """Held block centre minus the tool-centre point."""
        return self.block(color).pos - self.env.robot_obs()[:3]


def can_push(scene: SceneQueries, task: str, color: str, direction: str) -> bool:
    return scene.push_room(color, direction) >= PUSH_MIN_ROOM


def can_rotate(scene: SceneQueries, task: str, color: str, direction: str) -> bool:
    return scene.block(color).pos[0] <= REACH_X and bool(scene.clear_grasp_yaws(color).size)


def can_lift(scene: SceneQueries, task: str, color: str, surface: str) -> bool:
    return surface != "table" or bool(scene.clear_grasp_yaws(color).size)


def can_unstack(scene: SceneQueries, task: str) -> bool:
    return scene.unstack_color() is not None


def can_move_slider(scene: SceneQueries, task: str, direction: str) -> bool:
    return scene.joint_travel(task) > JOINT_MARGIN + SLIDER_MIN_MOVE


def can_move_drawer(scene: SceneQueries, task: str, direction: str) -> bool:
    return scene.joint_travel(task) > JOINT_MARGIN + DRAWER_MIN_MOVE


# What the scene must allow beyond the symbolic state, per task family (families not listed: nothing).
FAMILY_FEASIBILITY: dict[str, Callable[..., bool]] = {
    "rotate_block": can_rotate,
    "push_block": can_push,
    "move_slider": can_move_slider,
    "move_drawer": can_move_drawer,
    "lift_block": can_lift,
    "unstack_block": can_unstack,
}
