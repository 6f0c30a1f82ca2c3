"""A scripted play agent: performs each of CALVIN's 34 tasks from the env's true state, and
records play episodes (random applicable tasks back to back) with sparse language windows.

The agent reads block poses, joint values and the desk's geometry (`gym_calvin.sim.assets`) from the
env and plans each task as a few tool-pose waypoints (approach, contact, manipulate, retreat).
Every waypoint, speed, pause and grasp choice is drawn at random, and a slowly drifting offset is
added in free space, so that one task yields many different trajectories, as human play does.

It drives `CalvinEnv` in relative mode: at each step the planned absolute tool pose `a` becomes
CALVIN's relative action (`rel_action`), which is what the env executes and what play data
records, next to `a` itself as the absolute action. The env integrates relative actions into its
IK target, so a hand that is blocked (by a block under the fingers, a joint limit) would wind the
target ever further away until the arm folds into a pose it cannot leave; `bounded_step` keeps the
target within a few centimetres of the hand, as an operator lets go of a blocked motion.

    python -m gym_calvin.play.agent --trials 20   # per-task success rates under the oracles
"""

from __future__ import annotations

import argparse
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation, Slerp
from tqdm import tqdm

from gym_calvin.data.dataset import (
    ABSOLUTE_ACTION,
    ACTION,
    ENVIRONMENT_STATE,
    GRIPPER_IMAGE,
    STATE,
    STATIC_IMAGE,
    LanguageWindow,
)
from gym_calvin.env import CalvinEnv
from gym_calvin.protocol import chains
from gym_calvin.protocol.chains import (
    STATE_VALUES,
    initial_scene_obs,
    initial_states,
    next_state,
    symbolic_state,
)
from gym_calvin.protocol.language import TRAIN_SENTENCES
from gym_calvin.protocol.task_specs import TASK_NAMES, task_spec
from gym_calvin.protocol.tasks import DRAWER_MIN_MOVE, SLIDER_MIN_MOVE, is_task_done
from gym_calvin.sim import assets
from gym_calvin.sim.robot import REL_ORIENTATION_STEP, REL_POSITION_STEP, wrap_to_pi
from gym_calvin.sim.state import BLOCK_COLORS, BLOCK_PARTS, DESK, DRAWER, SLIDE_DOOR, SWITCH

OPEN, CLOSE = 1.0, -1.0

# Our design unless marked otherwise: distances in metres, steps at CALVIN's 30 Hz.
FINGERTIP_BELOW_TCP = 0.018  # the finger pads end this far beyond the tool-centre point (robot.py)
# Tool x this far inside the cabinet opening: the hand, about 0.2 m wide along the finger axis,
# reaches the front faces of the walls and of the door when it leans in (at 0.085 it shoved a
# half-open door and caught the right wall, seen in play). Grasping leans in less far than placing,
# which lowers the held block from above.
CABINET_GRASP_CLEARANCE = 0.1
CABINET_PLACE_CLEARANCE = 0.115
# Peak speeds of a move, kept under CALVIN's rel_actions limits of 0.02 m and 0.05 rad per step.
SPEED_RANGE = (0.011, 0.018)  # tool speed in free space, m/step
CONTACT_SPEED_RANGE = (0.005, 0.009)  # while pushing, pulling or sliding something
TURN_SPEED_RANGE = (0.03, 0.045)  # rad/step
RAMP_STEPS = (2, 4)  # a move speeds up and slows down over this many steps
PAUSE_RANGE = (0, 1)  # steps, between phases
GRIPPER_STEPS = (5, 8)  # steps to wait for the fingers to close or open (they take about 5)
DRIFT_DECAY = 0.9  # free-space offset: AR(1) decay per step
DRIFT_SIGMA = 0.0006  # and innovation, m
APPROACH_HEIGHT = (0.05, 0.10)  # above an object before descending to it
# Free moves pass the sliding door's handle at least this far in front of it or above it (the
# fingers of a tool leaning into the cabinet reach a few cm beyond the tool-centre point).
HANDLE_CLEARANCE = 0.06
# A free move from low in front of the desk (after opening the drawer, say) first rises to this
# height over the desk top: the straight line ran the arm into the open drawer, shutting it half way.
FRONT_RISE_CLEARANCE = 0.05
SETTLE_TOLERANCE = 0.006  # a waypoint counts as reached within this distance
SETTLE_MAX_STEPS = 15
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
SWITCH_YAW = 0.0  # fingers close along the switch's axis (or at SWITCH_YAW + pi: the hand is symmetric)
SWITCH_GRIP_DEPTH = (0.0, 0.006)  # fingertips this far past the switch's centre plane, short of the rail
FINGER_HALF_THICKNESS = 0.012  # closed fingers, half their extent along the finger axis
PREFERRED_YAW = np.pi / 2  # the neutral tool yaw: fingers close along world x
# The tool yaw with the wrist joint (panda_joint7, +-2.9 rad) mid-range: the neutral arm has yaw 1.5
# at joint 0.553 (robot.py). Turns keep the yaw within pi of this instead of taking the short
# way round, which can run the wrist into its limit (the arm then gives up position to turn).
WRIST_YAW_CENTER = 0.947
PUSH_DISTANCE = (0.13, 0.16)
ROTATE_ANGLE = (np.radians(72), np.radians(105))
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
MAX_TASK_STEPS = 600  # a task motion that runs longer is cut off
# How far the env's IK target may lead the measured tool (per axis): well above what free moves
# need, small enough that a blocked hand cannot wind the target away (`bounded_step`).
MAX_TARGET_LEAD = 0.03  # m
MAX_TARGET_TURN_LEAD = 0.2  # rad

# CALVIN task_D_D training split: 5,124 language windows over 512,077 frames.
CALVIN_D_WINDOWS = 5124
CALVIN_D_FRAMES = 512077
CALVIN_D_WINDOWS_PER_FRAME = CALVIN_D_WINDOWS / CALVIN_D_FRAMES
WINDOW_LENGTH = 64  # CALVIN lang_annotations: windows of nominally 64 frames, end inclusive
_PLAY_ENV_TASK = "open_drawer"  # any task: the play loop checks the oracles itself

# CALVIN task thresholds the plans aim past (tasks.py).
SLIDER_TARGET_MOVE = (0.19, 0.26)
DRAWER_TARGET_MOVE = (0.15, 0.2)
SWITCH_TARGET_MOVE = (0.07, 0.085)


def rel_action(absolute: np.ndarray, robot_obs: np.ndarray) -> np.ndarray:
    """CALVIN's rel_actions from an absolute action and the measured robot_obs (calvin_env
    utils): position clip(a - tcp, +-0.02) / 0.02, orientation clip(wrap(a - euler), +-0.05) / 0.05,
    gripper +-1."""
    absolute = np.asarray(absolute, dtype=np.float64)
    position = np.clip(absolute[:3] - robot_obs[:3], -REL_POSITION_STEP, REL_POSITION_STEP) / REL_POSITION_STEP
    turn = wrap_to_pi(absolute[3:6] - robot_obs[3:6])
    orientation = np.clip(turn, -REL_ORIENTATION_STEP, REL_ORIENTATION_STEP) / REL_ORIENTATION_STEP
    return np.r_[position, orientation, 1.0 if absolute[6] > 0 else -1.0]


def bounded_step(
    absolute: np.ndarray, robot_obs: np.ndarray, target_pos: np.ndarray, target_euler: np.ndarray
) -> np.ndarray:
    """`absolute` moved, where needed, so that its relative action leaves the env's IK target
    (`target_pos`, `target_euler`, which the action is added to) within `MAX_TARGET_LEAD` and
    `MAX_TARGET_TURN_LEAD` of the measured tool pose; otherwise `absolute` itself."""
    absolute = np.asarray(absolute, dtype=np.float64)
    tcp, euler = robot_obs[:3], robot_obs[3:6]
    step = np.clip(absolute[:3] - tcp, -REL_POSITION_STEP, REL_POSITION_STEP)
    lead = target_pos - tcp
    bounded = np.clip(step, -MAX_TARGET_LEAD - lead, MAX_TARGET_LEAD - lead)
    turn = np.clip(wrap_to_pi(absolute[3:6] - euler), -REL_ORIENTATION_STEP, REL_ORIENTATION_STEP)
    turn_lead = wrap_to_pi(target_euler - euler)
    bounded_turn = np.clip(turn, -MAX_TARGET_TURN_LEAD - turn_lead, MAX_TARGET_TURN_LEAD - turn_lead)
    if np.array_equal(bounded, step) and np.array_equal(bounded_turn, turn):
        return absolute
    bounded = np.clip(bounded, -REL_POSITION_STEP, REL_POSITION_STEP)
    bounded_turn = np.clip(bounded_turn, -REL_ORIENTATION_STEP, REL_ORIENTATION_STEP)
    return np.r_[tcp + bounded, wrap_to_pi(euler + bounded_turn), absolute[6]]


def speed_profile(steps: int, ramp: int) -> np.ndarray:
    """Fractions of a move done after each of `steps` steps: the speed ramps up linearly over
    `ramp` steps, holds, and ramps down over the last `ramp` (a trapezoid), ending at 1."""
    i = np.arange(1, steps + 1)
    speed = np.minimum(1.0, np.minimum(i, steps + 1 - i) / (ramp + 1))
    return np.minimum(np.cumsum(speed) / speed.sum(), 1.0)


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


def wrist_turn(start: Rotation, end: Rotation) -> float:
    """The yaw change from `start` to `end` within WRIST_YAW_CENTER +- pi (0 unless the fingers
    close horizontally at both ends, where the yaw is defined)."""
    if max(abs(start.as_matrix()[2, 1]), abs(end.as_matrix()[2, 1])) > 0.5:
        return 0.0
    a, b = (WRIST_YAW_CENTER + wrap_to_pi(tool_yaw(r) - WRIST_YAW_CENTER) for r in (start, end))
    return float(b - a)


def grasp_yaws(block_yaw: float, cube: bool) -> np.ndarray:
    """Tool yaws that close the fingers across a block's 4 cm side (any side for a cube)."""
    step = np.pi / 2 if cube else np.pi
    return wrap_to_pi(block_yaw + step * np.arange(round(2 * np.pi / step)))


def nearest_yaw(candidates: np.ndarray, preferred: float) -> float:
    return float(candidates[np.argmin(np.abs(wrap_to_pi(candidates - preferred)))])


@dataclass
class Waypoint:
    pos: np.ndarray
    rotation: Rotation
    gripper: float


class PlayAgent:
    """Plans and yields absolute actions (7: tool xyz, Euler xyz, gripper) for one task at a time."""

    def __init__(self, env: CalvinEnv, rng: np.random.Generator):
        if env.action_mode != "relative":
            raise ValueError("PlayAgent drives the env with CALVIN's relative actions: use action_mode='relative'")
        self.env = env
        self.rng = rng
        self.layout = env.tabletop.layout
        _, parts = assets.desk_parts(self.layout)
        self._parts = {part.name: part for part in parts}
        self._cmd: Waypoint | None = None
        self._drift = np.zeros(3)

    # --- reading the scene --------------------------------------------------------------------

    def _block(self, color: str):
        return self.env.scene_state().blocks[color]

    def _block_size(self, color: str) -> tuple[float, float, float]:
        return assets.BLOCK_SIZES[self.layout.block_sizes[color]]

    def _is_cube(self, color: str) -> bool:
        size = self._block_size(color)
        return size[0] == size[1]

    def _half_extent(self, color: str, yaw: float) -> np.ndarray:
        """Half extent in world x and y of a flat block with this yaw."""
        lx, ly, _ = self._block_size(color)
        c, s = abs(np.cos(yaw)), abs(np.sin(yaw))
        return 0.5 * np.array([lx * c + ly * s, lx * s + ly * c])

    def _part_box(self, part: str, pick: Callable[[assets.Box], float]) -> tuple[np.ndarray, np.ndarray]:
        """Centre and size of the box of a moving desk part that minimises `pick`, moved by the
        part's current joint value."""
        spec = self._parts[part]
        box = min(spec.boxes, key=pick)
        state = self.env.scene_state()
        joint = {SLIDE_DOOR: state.slider, DRAWER: state.drawer, SWITCH: state.switch}[part]
        return np.asarray(box.center) + joint * np.asarray(spec.axis), np.asarray(box.size)

    def _held_color(self) -> str | None:
        state = self.env.scene_state()
        held = [c for c in BLOCK_COLORS if chains.block_place(state, c, self.env.scene) == "grasped"]
        return held[0] if held else None

    # --- motion primitives --------------------------------------------------------------------

    def _measured(self) -> Waypoint:
        obs = self.env.robot_obs()
        return Waypoint(obs[:3].copy(), Rotation.from_euler("xyz", obs[3:6]), OPEN if obs[14] > 0 else CLOSE)

    def _action(self, waypoint: Waypoint, drift: bool) -> np.ndarray:
        if drift:
            self._drift = DRIFT_DECAY * self._drift + self.rng.normal(0.0, DRIFT_SIGMA, 3)
        else:
            self._drift = DRIFT_DECAY * self._drift
        self._cmd = waypoint
        return np.r_[waypoint.pos + self._drift, waypoint.rotation.as_euler("xyz"), waypoint.gripper]

    def _move(
        self,
        pos,
        rotation: Rotation | None = None,
        gripper: float | None = None,
        speed_range=SPEED_RANGE,
        drift: bool = True,
        settle: bool = True,
        detour: bool = True,
    ) -> Iterator[np.ndarray]:
        """Ease from the last commanded pose to `pos`/`rotation` at a random speed; a free-space
        move (`drift`, `detour`) from low in front of the desk rises first, one that would sweep
        the hand through the sliding door's handle goes round in front of it, and a turn goes the
        way round that the wrist can follow."""
        start = self._cmd
        rotation = start.rotation if rotation is None else rotation
        gripper = start.gripper if gripper is None else gripper
        pos = np.asarray(pos, dtype=float)
        if drift and detour:
            for find_via in (self._front_rise, self._handle_detour):
                via = find_via(start.pos, pos)
                if via is not None:
                    yield from self._move(via, rotation, gripper, speed_range, settle=False, detour=False)
                    start = self._cmd
        turn = wrist_turn(start.rotation, rotation)
        if abs(turn) > np.pi:  # the short way round passes the wrist's limit: go the long way
            halfway = Rotation.from_euler("z", turn / 2) * start.rotation
            yield from self._move(
                (start.pos + pos) / 2, halfway, gripper, speed_range, drift, settle=False, detour=False
            )
            start = self._cmd
        distance = np.linalg.norm(pos - start.pos)
        angle = (rotation * start.rotation.inv()).magnitude()
        ramp = int(self.rng.integers(*RAMP_STEPS, endpoint=True))
        steps = ramp + max(
            1,
            int(np.ceil(distance / self.rng.uniform(*speed_range))),
            int(np.ceil(angle / self.rng.uniform(*TURN_SPEED_RANGE))),
        )
        slerp = Slerp([0.0, 1.0], Rotation.concatenate([start.rotation, rotation]))
        for s in speed_profile(steps, ramp):
            yield self._action(Waypoint(start.pos + s * (pos - start.pos), slerp(s), gripper), drift)
        if settle:
            for _ in range(SETTLE_MAX_STEPS):
                if np.linalg.norm(self.env.robot_obs()[:3] - (pos + self._drift)) < SETTLE_TOLERANCE:
                    break
                yield self._action(self._cmd, drift=False)

    def _front_rise(self, start: np.ndarray, end: np.ndarray) -> np.ndarray | None:
        """The point above `start` at FRONT_RISE_CLEARANCE over the desk top if `start` is in front
        of the desk below that height and `end` is not, else None."""
        height = assets.DESK_TOP_Z + FRONT_RISE_CLEARANCE

        def low_in_front(point: np.ndarray) -> bool:
            return point[1] < -assets.DESK_HALF_Y and point[2] < height

        if not low_in_front(start) or low_in_front(end):
            return None
        return np.array([start[0], start[1], height])

    def _handle_detour(self, start: np.ndarray, end: np.ndarray) -> np.ndarray | None:
        """A point in front of the door handle if the line from `start` to `end` passes the
        handle's x closer to it than HANDLE_CLEARANCE (in front of it and above it), else None."""
        handle, size = self._part_box(SLIDE_DOOR, pick=lambda box: box.center[1])
        if not min(start[0], end[0]) < handle[0] < max(start[0], end[0]):
            return None
        at = start + (handle[0] - start[0]) / (end[0] - start[0]) * (end - start)
        front, top = handle[1] - size[1] / 2 - HANDLE_CLEARANCE, handle[2] + size[2] / 2 + HANDLE_CLEARANCE
        if at[1] < front or at[2] > top:
            return None
        return np.array([handle[0], front, at[2]])

    def _pause(self, low: int = PAUSE_RANGE[0], high: int = PAUSE_RANGE[1]) -> Iterator[np.ndarray]:
        for _ in range(int(self.rng.integers(low, high + 1))):
            yield self._action(self._cmd, drift=False)

    def _grip(self, gripper: float) -> Iterator[np.ndarray]:
        self._cmd = Waypoint(self._cmd.pos, self._cmd.rotation, gripper)
        yield from self._pause(*GRIPPER_STEPS)

    def _retreat_up(self, height=(0.04, 0.09)) -> Iterator[np.ndarray]:
        up = self._cmd.pos + (0.0, 0.0, self.rng.uniform(*height))
        yield from self._move(up, settle=False)

    # --- the task plans -----------------------------------------------------------------------

    def motion(self, task: str) -> Iterator[np.ndarray]:
        """Absolute actions that perform `task` from the env's current state, then back off."""
        spec = task_spec(task)
        self._cmd = self._measured()
        self._drift = np.zeros(3)
        plan = FAMILY_PLANS[spec.family](self, **spec.args)
        yield from self._pause()
        yield from plan
        yield from self._pause()

    def _grasp_rotation(self, color: str, preferred: float = PREFERRED_YAW, tilt: float = 0.0) -> Rotation:
        candidates = self._clear_grasp_yaws(color)
        if not candidates.size:
            candidates = grasp_yaws(float(self._block(color).euler[2]), self._is_cube(color))
        return tool_rotation(nearest_yaw(candidates, preferred + self.rng.normal(0.0, 0.15)), tilt)

    def _grasp_from_above(self, color: str, preferred: float = PREFERRED_YAW) -> Iterator[np.ndarray]:
        block = self._block(color)
        rotation = self._grasp_rotation(color, preferred)
        grasp = block.pos + (*self.rng.normal(0.0, 0.002, 2), self.rng.uniform(*GRASP_TCP_ABOVE_CENTER))
        grasp[2] = max(grasp[2], block.pos[2] - assets.BLOCK_HEIGHT / 2 + FINGERTIP_BELOW_TCP + 0.008)
        above = grasp + (*self.rng.normal(0.0, 0.01, 2), self.rng.uniform(*APPROACH_HEIGHT))
        yield from self._move(above, rotation, OPEN)
        yield from self._pause()
        yield from self._move(grasp, drift=False, speed_range=CONTACT_SPEED_RANGE)
        yield from self._grip(CLOSE)

    def _lift(self, color: str, surface: str) -> Iterator[np.ndarray]:
        if surface == "slider":
            yield from self._uncover(color)
            yield from self._grasp_in_cabinet(color)
            up = self._cmd.pos + (0.0, 0.0, self.rng.uniform(*LIFT_HEIGHT[surface]))
            yield from self._move(up, drift=False, speed_range=CONTACT_SPEED_RANGE)
            yield from self._pause()
            out = self._cmd.pos + (0.0, -CABINET_BACK_OFF - self.rng.uniform(0.0, 0.05), 0.0)
            yield from self._move(out, settle=False)
            return
        yield from self._grasp_from_above(color)
        up = self._cmd.pos + (*self.rng.normal(0.0, 0.01, 2), self.rng.uniform(*LIFT_HEIGHT[surface]))
        yield from self._move(up)

    def _cabinet_opening(self, near: float | None = None) -> tuple[float, float]:
        """The x-span of the cabinet that the sliding door leaves open: on the side of the door
        that x `near` lies on, or the wider side."""
        shelf_lo, shelf_hi = self.layout.shelf_x
        door_lo, door_hi = np.asarray(self.layout.door_x) - self.env.scene_state().slider
        if near is None:
            left = door_lo - shelf_lo > shelf_hi - door_hi
        else:
            left = near < (door_lo + door_hi) / 2
        return (shelf_lo, door_lo) if left else (door_hi, shelf_hi)

    def _cabinet_x(self, x: float, clearance: float, near: float | None = None) -> float:
        """The nearest tool x at least `clearance` inside the open part of the cabinet."""
        lo, hi = self._cabinet_opening(near)
        return float(np.clip(x, lo + clearance, max(lo + clearance, hi - clearance)))

    def _uncover(self, color: str) -> Iterator[np.ndarray]:
        """Slide the door further off a shelf block that it half hides (CALVIN counts the block
        as reachable once the door is past its threshold), as far as the hand needs."""
        x = float(self._block(color).pos[0])
        slack = CABINET_GRASP_CLEARANCE - CABINET_GRASP_SIDE
        door_lo, door_hi = self.layout.door_x
        # The door spans door_x - slider: the hand reaches the block left of the door while
        # slider <= left_max, right of it while slider >= right_min.
        left_max, right_min = door_lo - slack - x, door_hi + slack - x
        slider = self.env.scene_state().slider
        if slider <= left_max or slider >= right_min:
            return
        if x < (door_lo + door_hi) / 2 - slider:
            target = left_max - self.rng.uniform(*UNCOVER_MARGIN)
        else:
            target = right_min + self.rng.uniform(*UNCOVER_MARGIN)
        yield from self._slide_door_to(
            float(np.clip(target, JOINT_END_MARGIN, self.layout.slide_upper - JOINT_END_MARGIN))
        )

    def _grasp_in_cabinet(self, color: str) -> Iterator[np.ndarray]:
        """Lean in straight from the front, fingers level along x, and close on the block's front
        part (the hand stays clear of the cabinet walls); closing squares and centres the block."""
        block = self._block(color)
        turn = self.rng.normal(0.0, CABINET_TURN_SIGMA)
        rotation = Rotation.from_euler("z", turn) * tool_rotation(PREFERRED_YAW, self.rng.uniform(*CABINET_GRASP_TILT))
        heading = np.array([-np.sin(turn), np.cos(turn), 0.0])
        grasp = block.pos - self.rng.uniform(*CABINET_GRASP_SHORT) * heading
        x = self._cabinet_x(grasp[0] + self.rng.normal(0.0, 0.002), CABINET_GRASP_CLEARANCE, near=block.pos[0])
        grasp[0] = np.clip(x, block.pos[0] - CABINET_GRASP_SIDE, block.pos[0] + CABINET_GRASP_SIDE)
        grasp[2] = block.pos[2] + self.rng.uniform(*CABINET_GRASP_ABOVE)
        front = grasp - self.rng.uniform(*CABINET_REACH) * heading + (0.0, 0.0, self.rng.uniform(0.01, 0.03))
        # Lean over while high and in front of the cabinet, so the arm sweeps nothing on the desk.
        yield from self._move(front + (0.0, -0.03, self.rng.uniform(0.06, 0.1)), rotation, OPEN, settle=False)
        yield from self._move(front)
        yield from self._move(grasp, drift=False, speed_range=CONTACT_SPEED_RANGE)
        yield from self._grip(CLOSE)

    def _rotate(self, color: str, direction: str) -> Iterator[np.ndarray]:
        sign = 1.0 if direction == "left" else -1.0
        angle = sign * self.rng.uniform(*ROTATE_ANGLE)
        # Grasp on the side that leaves the wrist room to turn.
        yield from self._grasp_from_above(color, preferred=PREFERRED_YAW - angle / 2)
        grasp = self._cmd.pos.copy()
        yield from self._move(
            grasp + (0.0, 0.0, self.rng.uniform(0.01, 0.025)), drift=False, speed_range=CONTACT_SPEED_RANGE
        )
        turned = Rotation.from_euler("z", angle) * self._cmd.rotation
        yield from self._move(self._cmd.pos, turned, drift=False)
        yield from self._move(grasp + (0.0, 0.0, 0.002), drift=False, speed_range=CONTACT_SPEED_RANGE)
        yield from self._grip(OPEN)
        yield from self._retreat_up()

    def _push_x(self, color: str, dx: float) -> Iterator[np.ndarray]:
        """Push a table block along world x by `dx` with the closed fingers."""
        block = self._block(color)
        half = self._half_extent(color, float(block.euler[2]))
        side = -np.sign(dx)
        z = block.pos[2] - assets.BLOCK_HEIGHT / 2 + FINGERTIP_BELOW_TCP + self.rng.uniform(0.008, 0.018)
        start = np.array(
            [block.pos[0] + side * (half[0] + PUSH_FINGER_START), block.pos[1] + self.rng.normal(0.0, 0.006), z]
        )
        rotation = tool_rotation(PREFERRED_YAW + self.rng.normal(0.0, 0.2))
        yield from self._move(start + (0.0, 0.0, self.rng.uniform(*APPROACH_HEIGHT)), rotation, CLOSE)
        yield from self._move(start, drift=False, speed_range=CONTACT_SPEED_RANGE)
        yield from self._pause()
        yield from self._move(start + (dx, 0.0, 0.0), drift=False, speed_range=CONTACT_SPEED_RANGE)

    def push_room(self, color: str, direction: str) -> float:
        """How far a table block can be pushed along x before it nears the desk's edge, the end of
        the arm's reach, another block or the button; 0 for a block already out of reach or with
        another block where the fingers would come down behind it."""
        state = self.env.scene_state()
        block = state.blocks[color]
        half = self._half_extent(color, float(block.euler[2]))
        sign = 1.0 if direction == "right" else -1.0
        if block.pos[0] > REACH_X:
            return 0.0
        end = (
            min(assets.DESK_HALF_X - DESK_MARGIN - half[0], REACH_X)
            if sign > 0
            else (-assets.DESK_HALF_X + DESK_MARGIN + half[0])
        )
        room = sign * (end - block.pos[0])
        button = assets.BUTTON_FOOTPRINT / 2
        obstacles = [(np.asarray(self.layout.button_xy), np.array([button, button]))]
        obstacles += [
            (other.pos[:2], self._half_extent(c, float(other.euler[2])))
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

    def feasible(self, task: str) -> bool:
        """Whether the agent can do `task` in the scene as it is (the symbolic state allows more:
        a block with another one right beside it cannot be pushed towards it, nor grasped across
        it, and a drawer half open can be moved by less than CALVIN's threshold either way)."""
        spec = task_spec(task)
        check = FAMILY_FEASIBILITY.get(spec.family)
        return True if check is None else check(self, task, **spec.args)

    def _can_push(self, task: str, color: str, direction: str) -> bool:
        return self.push_room(color, direction) >= PUSH_MIN_ROOM

    def _can_rotate(self, task: str, color: str, direction: str) -> bool:
        return self._block(color).pos[0] <= REACH_X and bool(self._clear_grasp_yaws(color).size)

    def _can_lift(self, task: str, color: str, surface: str) -> bool:
        return surface != "table" or bool(self._clear_grasp_yaws(color).size)

    def _can_unstack(self, task: str) -> bool:
        return self._unstack_color() is not None

    def _can_move_joint(self, task: str, direction: str) -> bool:
        threshold = DRAWER_MIN_MOVE if "drawer" in task else SLIDER_MIN_MOVE
        return self.joint_travel(task) > JOINT_MARGIN + threshold

    def joint_travel(self, task: str) -> float:
        """How far the agent can move the drawer or the sliding door the way `task` asks."""
        state = self.env.scene_state()
        if task == "open_drawer":
            return assets.DRAWER_UPPER - JOINT_END_MARGIN - state.drawer
        if task == "close_drawer":
            return state.drawer
        if task == "move_slider_left":
            return self.layout.slide_upper - JOINT_END_MARGIN - state.slider
        return state.slider - JOINT_END_MARGIN

    def _clear_grasp_yaws(self, color: str) -> np.ndarray:
        """The grasp yaws (`grasp_yaws`) whose open fingers, lowered onto the block, meet no
        other block lying at its height."""
        state = self.env.scene_state()
        block = state.blocks[color]
        yaws = grasp_yaws(float(block.euler[2]), self._is_cube(color))
        clear = np.ones(len(yaws), dtype=bool)
        for other_color, other in state.blocks.items():
            if other_color == color or abs(other.pos[2] - block.pos[2]) > assets.BLOCK_HEIGHT / 2:
                continue
            lx, ly, _ = self._block_size(other_color)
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

    def _push_block(self, color: str, direction: str) -> Iterator[np.ndarray]:
        block = self._block(color)
        half = self._half_extent(color, float(block.euler[2]))
        sign = 1.0 if direction == "right" else -1.0
        distance = min(self.rng.uniform(*PUSH_DISTANCE), max(self.push_room(color, direction), 0.0))
        yield from self._push_x(color, sign * (distance + half[0] + PUSH_FINGER_START - FINGER_HALF_THICKNESS))
        yield from self._move(self._cmd.pos - (sign * 0.02, 0.0, 0.0), drift=False, settle=False)
        yield from self._retreat_up()

    def _move_slider(self, direction: str) -> Iterator[np.ndarray]:
        slider = self.env.scene_state().slider
        if direction == "left":
            target = min(self.layout.slide_upper - JOINT_END_MARGIN, slider + self.rng.uniform(*SLIDER_TARGET_MOVE))
        else:
            target = max(JOINT_END_MARGIN, slider - self.rng.uniform(*SLIDER_TARGET_MOVE))
        yield from self._slide_door_to(target)

    def _slide_door_to(self, target: float) -> Iterator[np.ndarray]:
        """Push the door handle sideways with the closed fingers until the joint is at `target`,
        the tool leaning forward so that the hand stays clear of the door."""
        handle, size = self._part_box(SLIDE_DOOR, pick=lambda box: box.center[1])
        slider = self.env.scene_state().slider
        # The door moves toward -x as the joint grows (assets: axis (-1, 0, 0)).
        dx = slider - target
        side = -np.sign(dx)
        rotation = tool_rotation(PREFERRED_YAW + self.rng.normal(0.0, 0.15), self.rng.uniform(*SLIDER_PUSH_TILT))
        contact = np.array(
            [
                handle[0] + side * (size[0] / 2 + FINGER_HALF_THICKNESS + self.rng.uniform(0.005, 0.015)),
                handle[1] - self.rng.uniform(0.003, 0.008),  # short of the door: pressing it jams the slide
                handle[2] + self.rng.uniform(-0.03, 0.0),
            ]
        )
        yield from self._move(contact + (0.0, -0.06, self.rng.uniform(0.0, 0.04)), rotation, CLOSE)
        yield from self._move(contact, drift=False)
        yield from self._move(contact + (dx + side * 0.01, 0.0, 0.0), drift=False, speed_range=CONTACT_SPEED_RANGE)
        yield from self._move(self._cmd.pos + (side * 0.02, -self.rng.uniform(0.05, 0.09), 0.02), settle=False)

    def _approach_front(
        self,
        pregrasp: np.ndarray,
        rotation: Rotation,
        back: float = 0.05,
        ahead: float = 0.05,
        gripper: float | None = OPEN,
    ) -> Iterator[np.ndarray]:
        """Cross to `pregrasp`'s x in front of it (at least `back` in front of the hand's y and
        `ahead` in front of the pregrasp's), turning to `rotation` and setting `gripper` (None:
        as it is) on the way, then come to it."""
        via = np.array(
            [pregrasp[0], min(self._cmd.pos[1] - back, pregrasp[1] - ahead), max(pregrasp[2], self._cmd.pos[2])]
        )
        yield from self._move(via, rotation, gripper, settle=False)
        yield from self._move(pregrasp)

    def _move_drawer(self, direction: str) -> Iterator[np.ndarray]:
        return self._open_drawer() if direction == "open" else self._close_drawer()

    def _open_drawer(self) -> Iterator[np.ndarray]:
        """Grasp the handle from the front, fingers closing vertically, and pull."""
        handle, size = self._part_box(DRAWER, pick=lambda box: box.center[1])
        drawer = self.env.scene_state().drawer
        target = min(assets.DRAWER_UPPER - JOINT_END_MARGIN, drawer + self.rng.uniform(*DRAWER_TARGET_MOVE))
        up = self.rng.choice([-1.0, 1.0])
        rotation = forward_rotation((0.0, 0.0, up)) * Rotation.from_euler("z", self.rng.normal(0.0, 0.05))
        front_y = handle[1] - size[1] / 2
        grasp = np.array([handle[0] + self.rng.uniform(-0.03, 0.03), front_y - self.rng.uniform(0.0, 0.006), handle[2]])
        yield from self._approach_front(grasp - (0.0, self.rng.uniform(0.06, 0.1), 0.0), rotation)
        yield from self._move(grasp, drift=False, speed_range=CONTACT_SPEED_RANGE)
        yield from self._grip(CLOSE)
        # The drawer opens toward -y (assets: axis (0, -1, 0)).
        yield from self._move(grasp - (0.0, target - drawer, 0.0), drift=False, speed_range=CONTACT_SPEED_RANGE)
        yield from self._grip(OPEN)
        yield from self._move(self._cmd.pos - (0.0, self.rng.uniform(0.04, 0.07), -0.02), settle=False)

    def _close_drawer(self) -> Iterator[np.ndarray]:
        """Push the drawer's front panel, above the handle, with the closed fingers."""
        panel, size = self._part_box(DRAWER, pick=lambda box: abs(box.center[1] + assets.DESK_HALF_Y + 0.01))
        x = panel[0] + self.rng.uniform(-0.1, 0.1)
        top = panel[2] + size[2] / 2
        z = top + FINGERTIP_BELOW_TCP - self.rng.uniform(0.012, 0.02)
        front = panel[1] - size[1] / 2 - 0.03
        rotation = tool_rotation(PREFERRED_YAW + self.rng.normal(0.0, 0.2))
        yield from self._move((x, front - 0.02, z + self.rng.uniform(*APPROACH_HEIGHT)), rotation, CLOSE)
        yield from self._move((x, front, z), drift=False)
        closed_front = -assets.DESK_HALF_Y - size[1] - 0.008
        yield from self._move(
            (x, closed_front + self.rng.uniform(0.0, 0.004), z), drift=False, speed_range=CONTACT_SPEED_RANGE
        )
        yield from self._move(self._cmd.pos - (0.0, self.rng.uniform(0.03, 0.06), 0.0), settle=False)
        yield from self._retreat_up()

    def _toggle_light(self, light: str, on: bool) -> Iterator[np.ndarray]:
        """The bulb follows the switch; the LED toggles at each press of the button."""
        return self._switch(on=on) if light == "lightbulb" else self._press_button()

    def _press_button(self) -> Iterator[np.ndarray]:
        x, y = self.layout.button_xy
        point = np.array([x, y, assets.BUTTON_TOP_Z + FINGERTIP_BELOW_TCP]) + (*self.rng.normal(0.0, 0.006, 2), 0.0)
        rotation = tool_rotation(PREFERRED_YAW + self.rng.normal(0.0, 0.3))
        yield from self._move(point + (0.0, 0.0, self.rng.uniform(*APPROACH_HEIGHT)), rotation, CLOSE)
        yield from self._move(point + (0.0, 0.0, 0.005), drift=False)
        pressed = point - (0.0, 0.0, assets.BUTTON_UPPER * self.rng.uniform(0.8, 1.0))
        yield from self._move(pressed, drift=False, speed_range=CONTACT_SPEED_RANGE)
        yield from self._pause(2, 5)
        yield from self._retreat_up()

    def _switch(self, on: bool) -> Iterator[np.ndarray]:
        """Grip the switch by its two ends, the tool pointing into the rail, and slide it."""
        switch, _ = self._part_box(SWITCH, pick=lambda box: 0.0)
        q = self.env.scene_state().switch
        move = self.rng.uniform(*SWITCH_TARGET_MOVE)
        target = min(assets.SWITCH_UPPER, q + move) if on else max(0.0, q - move)
        # The rail's normal, toward the rail: perpendicular to the switch axis (0, 0.5, 0.866).
        _, ay, az = assets.SWITCH_AXIS
        tilt = float(np.arctan2(az, ay))  # tool z = (0, sin tilt, -cos tilt) = (0, az, -ay)
        rotation = self._nearer_grip(
            tool_rotation(SWITCH_YAW + self.rng.normal(0.0, 0.04), tilt + self.rng.normal(0.0, 0.04))
        )
        normal = np.array([0.0, az, -ay])
        depth = self.rng.uniform(*SWITCH_GRIP_DEPTH)
        grasp = switch + (depth - FINGERTIP_BELOW_TCP) * normal + (self.rng.normal(0.0, 0.002), 0.0, 0.0)
        pregrasp = grasp - 0.06 * normal + (0.0, 0.0, self.rng.uniform(0.0, 0.03))
        # The straight line from the left half of the desk runs the fingers into the cabinet's right end.
        yield from self._approach_front(pregrasp, rotation, back=0.0, ahead=0.04)
        yield from self._move(grasp, drift=False, speed_range=CONTACT_SPEED_RANGE)
        yield from self._grip(CLOSE)
        moved = grasp + (target - q) * np.asarray(assets.SWITCH_AXIS)
        yield from self._move(moved, drift=False, speed_range=CONTACT_SPEED_RANGE)
        yield from self._grip(OPEN)
        yield from self._move(self._cmd.pos - self.rng.uniform(0.05, 0.08) * normal, settle=False)

    def _nearer_grip(self, rotation: Rotation) -> Rotation:
        """`rotation` or the same grip with the hand turned half round its axis, whichever is the
        smaller turn from the commanded pose (a turn of nearly a full half turn towards a tilted
        grip ran the wrist into its limit, and the arm gave up position to turn)."""
        flipped = rotation * Rotation.from_euler("z", np.pi)
        current = self._cmd.rotation
        return min((rotation, flipped), key=lambda r: (r * current.inv()).magnitude())

    def _held_offset(self, color: str) -> np.ndarray:
        """Held block centre minus the tool-centre point."""
        return self._block(color).pos - self.env.robot_obs()[:3]

    def _release_at(self, block_center: np.ndarray, color: str) -> Iterator[np.ndarray]:
        """Carry the held block so its centre reaches `block_center`, then let go and back off."""
        offset = self._held_offset(color)
        target = np.asarray(block_center) - offset
        yield from self._move(target + (0.0, 0.0, self.rng.uniform(*APPROACH_HEIGHT)))
        yield from self._move(target, drift=False, speed_range=CONTACT_SPEED_RANGE)
        yield from self._grip(OPEN)
        yield from self._retreat_up()

    def _place(self, surface: str) -> Iterator[np.ndarray]:
        return self._place_in_slider() if surface == "slider" else self._place_in_drawer()

    def _place_in_drawer(self) -> Iterator[np.ndarray]:
        color = self._held_color()
        if color is None:
            return
        drawer = self.env.scene_state().drawer
        x = self.layout.drawer_x + self.rng.uniform(-0.1, 0.1)
        # The part of the drawer in front of the desk top: y in [-0.181 - drawer, -0.181].
        y = -assets.DESK_HALF_Y - drawer * self.rng.uniform(0.35, 0.6)
        z = assets.DRAWER_FLOOR_TOP_Z + assets.BLOCK_HEIGHT / 2 + self.rng.uniform(0.01, 0.03)
        yield from self._move(self._cmd.pos + (0.0, 0.0, 0.04))
        yield from self._release_at((x, y, z), color)

    def _place_in_slider(self) -> Iterator[np.ndarray]:
        color = self._held_color()
        if color is None:
            return
        lo, hi = self._cabinet_opening()
        x = self._cabinet_x(self.rng.uniform(lo, hi), CABINET_PLACE_CLEARANCE)
        y = 0.09 + self.rng.normal(0.0, 0.008)
        z = assets.SHELF_TOP_Z + assets.BLOCK_HEIGHT / 2 + self.rng.uniform(0.008, 0.015)
        offset = self._held_offset(color)
        tilt = self.rng.uniform(*CABINET_PLACE_TILT)
        rotation = tool_rotation(tool_yaw(self._cmd.rotation), tilt)
        target = np.array([x, y, z]) - offset
        front = target + (0.0, -CABINET_BACK_OFF - self.rng.uniform(0.0, 0.04), self.rng.uniform(0.02, 0.05))
        # Cross well in front of the door: the leaning hand carries the block ahead of the tool,
        # and along the door's face it caught the handle and dragged the door along.
        yield from self._approach_front(front, rotation, back=0.0, ahead=CABINET_CROSS_AHEAD, gripper=None)
        offset = self._held_offset(color)
        target = np.array([x, y, z]) - offset
        yield from self._move(target, drift=False, speed_range=CONTACT_SPEED_RANGE)
        yield from self._grip(OPEN)
        yield from self._move(self._cmd.pos + (0.0, -CABINET_BACK_OFF - 0.03, 0.01), settle=False)

    def _stack(self) -> Iterator[np.ndarray]:
        color = self._held_color()
        if color is None:
            return
        state = self.env.scene_state()
        bottoms = [c for c in BLOCK_COLORS if c != color and chains.block_place(state, c, self.env.scene) == "table"]
        if not bottoms:
            return
        bottom = state.blocks[bottoms[int(self.rng.integers(len(bottoms)))]]
        yield from self._move(self._cmd.pos + (0.0, 0.0, 0.05))
        # Turn the held block onto the bottom block's yaw (modulo half a turn).
        held_yaw = float(self._block(color).euler[2])
        turn = wrap_to_pi(float(bottom.euler[2]) - held_yaw)
        turn = turn - np.pi * np.round(turn / np.pi)
        rotation = Rotation.from_euler("z", turn) * self._cmd.rotation
        yield from self._move(self._cmd.pos, rotation)
        center = bottom.pos + (*self.rng.normal(0.0, 0.003, 2), assets.BLOCK_HEIGHT + self.rng.uniform(0.004, 0.01))
        yield from self._release_at(center, color)

    def _free_table_spot(self, avoid: list[np.ndarray]) -> np.ndarray:
        (x0, x1), (y0, y1) = self.layout.surfaces["table"]
        for _ in range(100):
            spot = np.array([self.rng.uniform(x0, x1), self.rng.uniform(y0, y1)])
            if all(np.linalg.norm(spot - a[:2]) > 0.1 for a in avoid):
                return spot
        return spot

    def _unstack_color(self) -> str | None:
        """The top block of a stack the agent can take off: one touching blocks only (CALVIN's
        unstack oracle needs that: a top block also against the button does not count), within
        REACH_X as for pushes and rotations, and STACK_CABINET_CLEARANCE in front of the cabinet's
        door (the hand comes down from above)."""
        state = self.env.scene_state()
        for color in BLOCK_COLORS:
            block = state.blocks[color]
            if (
                chains.block_place(state, color, self.env.scene) == "stacked_top"
                and block.contacts <= set(BLOCK_PARTS)
                and block.pos[0] <= REACH_X
                and block.pos[1] < assets.DOOR_Y[0] - STACK_CABINET_CLEARANCE
            ):
                return color
        return None

    def _unstack(self) -> Iterator[np.ndarray]:
        color = self._unstack_color()
        if color is None:
            return
        yield from self._grasp_from_above(color)
        yield from self._move(self._cmd.pos + (0.0, 0.0, self.rng.uniform(0.06, 0.1)), drift=False)
        others = [b.pos for c, b in self.env.scene_state().blocks.items() if c != color]
        spot = self._free_table_spot(others)
        z = assets.DESK_TOP_Z + assets.BLOCK_HEIGHT / 2 + self.rng.uniform(0.004, 0.01)
        yield from self._release_at((*spot, z), color)

    def _push_into_drawer(self) -> Iterator[np.ndarray]:
        state = self.env.scene_state()
        table = [c for c in BLOCK_COLORS if state.blocks[c].contacts == {DESK}]
        if not table:
            return
        color = table[0]
        block = self._block(color)
        half = self._half_extent(color, float(block.euler[2]))
        # First bring the block in front of the drawer if it lies beside it.
        lo = self.layout.drawer_x - assets.DRAWER_WIDTH / 2 + half[0] + 0.04
        hi = self.layout.drawer_x + assets.DRAWER_WIDTH / 2 - half[0] - 0.04
        if not lo <= block.pos[0] <= hi:
            goal = self.rng.uniform(lo, hi)
            yield from self._push_x(color, goal - block.pos[0])
            yield from self._retreat_up()
            block = self._block(color)
            half = self._half_extent(color, float(block.euler[2]))
        z = block.pos[2] - assets.BLOCK_HEIGHT / 2 + FINGERTIP_BELOW_TCP + self.rng.uniform(0.008, 0.018)
        start = np.array([block.pos[0] + self.rng.normal(0.0, 0.003), block.pos[1] + half[1] + 0.03, z])
        # Leaning forward keeps the hand off the sliding door's handle behind the block.
        rotation = tool_rotation(PREFERRED_YAW + self.rng.normal(0.0, 0.2), self.rng.uniform(*PUSH_IN_TILT))
        yield from self._move(start + (0.0, 0.0, self.rng.uniform(*APPROACH_HEIGHT)), rotation, CLOSE)
        yield from self._move(start, drift=False)
        edge = -assets.DESK_HALF_Y - self.rng.uniform(0.02, 0.04)
        yield from self._move((start[0], edge, z), drift=False, speed_range=CONTACT_SPEED_RANGE, settle=False)
        yield from self._move(self._cmd.pos + (0.0, 0.05, 0.1), settle=False)


# One plan per task family (`protocol.task_specs`), called with the task's arguments.
FAMILY_PLANS: dict[str, Callable[..., Iterator[np.ndarray]]] = {
    "rotate_block": PlayAgent._rotate,
    "push_block": PlayAgent._push_block,
    "move_slider": PlayAgent._move_slider,
    "move_drawer": PlayAgent._move_drawer,
    "lift_block": PlayAgent._lift,
    "place_block": PlayAgent._place,
    "stack_block": PlayAgent._stack,
    "unstack_block": PlayAgent._unstack,
    "toggle_light": PlayAgent._toggle_light,
    "push_into_drawer": PlayAgent._push_into_drawer,
}
# What the scene must allow beyond the symbolic state, per family (families not listed: nothing).
FAMILY_FEASIBILITY: dict[str, Callable[..., bool]] = {
    "rotate_block": PlayAgent._can_rotate,
    "push_block": PlayAgent._can_push,
    "move_slider": PlayAgent._can_move_joint,
    "move_drawer": PlayAgent._can_move_joint,
    "lift_block": PlayAgent._can_lift,
    "unstack_block": PlayAgent._can_unstack,
}


def settle(env: CalvinEnv) -> dict:
    """One step that holds the robot still; returns its observation. (Contacts are valid right
    after `reset`, so the play loop and `success_rates` start from the reset's observation.)"""
    hold = np.zeros(7, dtype=np.float32)
    hold[6] = env.robot_obs()[14]
    observation, *_ = env.step(hold)
    return observation


@dataclass
class TaskResult:
    done_at: int | None  # step (from the motion's first) at which the oracle first fired
    steps: int
    observation: dict  # the env's observation after the last step


def perform(
    env: CalvinEnv,
    agent: PlayAgent,
    task: str,
    observation: dict | None,
    on_step: Callable | None = None,
    on_done: Callable | None = None,
) -> TaskResult:
    """Run the agent's motion for `task` in `env` from `observation` (the env's current one).

    `on_step(observation, rel_action, absolute_action)` is called before each step with the
    observation the action was chosen in; the rel_action is exactly what the env executes.
    `on_done()` is called once, right after the step at which the task's oracle first fires.
    """
    start = env.scene_state()
    done_at = None
    steps = 0
    for absolute in agent.motion(task):
        if steps >= MAX_TASK_STEPS:
            break
        robot_obs = env.robot_obs()
        absolute = bounded_step(absolute, robot_obs, env.robot.target_pos, env.robot.target_euler)
        action = rel_action(absolute, robot_obs)
        if on_step is not None:
            on_step(observation, action, absolute)
        observation, *_ = env.step(action.astype(np.float32))
        if done_at is None and is_task_done(task, start, env.scene_state()):
            done_at = steps
            if on_done is not None:
                on_done()
        steps += 1
    return TaskResult(done_at, steps, observation)


def success_rates(tasks=TASK_NAMES, trials: int = 20, scene: str = "D", seed: int = 0) -> dict[str, float]:
    """Each task's success rate under its oracle from `trials` random start states in which it
    applies (`chains.sample_task_initial_state`, drawn by the env's reset)."""
    rates = {}
    for t, task in enumerate(tqdm(tasks, desc="tasks")):
        env = CalvinEnv(scene=scene, task=task, obs_type="state")
        try:
            agent = PlayAgent(env, np.random.default_rng([seed, t]))
            successes = 0
            for trial in range(trials):
                observation, _ = env.reset(seed=seed * 100_003 + t * 1009 + trial)
                successes += perform(env, agent, task, observation).done_at is not None
            rates[task] = successes / trials
        finally:
            env.close()
    return rates


# --- play episodes ---------------------------------------------------------------------------


@dataclass
class PlayEpisode:
    """One recorded play episode: per-frame arrays (keys of the dataset's features) and a window
    for each completed task."""

    frames: dict[str, np.ndarray]
    windows: list[LanguageWindow]
    completed: list[tuple[int, str]] = field(default_factory=list)  # (frame shown done, task), inside the episode
    attempts: list[tuple[str, bool]] = field(default_factory=list)  # (task, whether its oracle fired), in order

    @property
    def num_frames(self) -> int:
        return len(self.frames[ACTION])


def applicable_tasks(symbolic: dict) -> list[str]:
    """Tasks CALVIN's state machine allows in `symbolic` (none where a block is off the map)."""
    if any(symbolic[key] not in allowed for key, allowed in STATE_VALUES.items()):
        return []
    return [task for task in TASK_NAMES if next_state(symbolic, task) is not None]


def play_tasks(symbolic: dict) -> list[str]:
    """The applicable tasks the play loop chooses from: all but those after which no task would be
    left (lifting the last free block while the drawer is closed and the open cabinet side is
    taken, for instance: CALVIN has no task that puts a held block back on the table)."""
    return [task for task in _open_tasks(symbolic) if _open_tasks(next_state(symbolic, task))]


def _open_tasks(symbolic: dict) -> list[str]:
    """The applicable tasks but placing a block in the cabinet's open side when a block already
    sits there (CALVIN's initial states never have two blocks on one side, and the hand cannot
    fit between two of them to lift either one again)."""
    tasks = applicable_tasks(symbolic)
    side = f"slider_{symbolic['slider']}"
    if any(symbolic[f"{color}_block"] == side for color in BLOCK_COLORS):
        tasks = [task for task in tasks if task != "place_in_slider"]
    return tasks


def play_episode(
    scene: str, length: int, seed, cameras: bool, task_weights: dict[str, float] | None = None
) -> PlayEpisode:
    """Record one play episode of at most `length` frames: the task attempts that fit whole (fewer
    if no task applies any more), or the first `length` frames if not even one fits. Each next task
    is drawn among those the agent can do, uniformly or in proportion to `task_weights` (positive;
    1 for a task it leaves out). Every completed task gets a window with a random training
    paraphrase; which of them a dataset keeps is the generator's choice (scripts/generate_play_data.py)."""
    rng = np.random.default_rng(seed)
    env = CalvinEnv(scene=scene, task=_PLAY_ENV_TASK, obs_type="pixels_agent_pos" if cameras else "state")
    try:
        starts = initial_states()
        symbolic = starts[int(rng.integers(len(starts)))]
        options = {"scene_obs": initial_scene_obs(symbolic, scene, rng)}
        observation, _ = env.reset(seed=int(rng.integers(2**31)), options=options)
        agent = PlayAgent(env, rng)
        columns: dict[str, list] = {STATE: [], ENVIRONMENT_STATE: [], ACTION: [], ABSOLUTE_ACTION: []}
        if cameras:
            columns.update({STATIC_IMAGE: [], GRIPPER_IMAGE: []})

        def record(obs: dict, rel_action: np.ndarray, absolute_action: np.ndarray) -> None:
            columns[STATE].append(obs["agent_pos"])
            columns[ENVIRONMENT_STATE].append(obs["environment_state"])
            columns[ACTION].append(rel_action.astype(np.float32))
            columns[ABSOLUTE_ACTION].append(absolute_action.astype(np.float32))
            if cameras:
                columns[STATIC_IMAGE].append(obs["pixels"]["static"])
                columns[GRIPPER_IMAGE].append(obs["pixels"]["gripper"])

        completed, attempts, ends = [], [], []  # ends: the frame after each attempt
        while len(columns[ACTION]) < length:
            tasks = [task for task in play_tasks(symbolic_state(env.scene_state(), scene)) if agent.feasible(task)]
            if not tasks:
                break
            if task_weights is None:
                task = tasks[int(rng.integers(len(tasks)))]
            else:
                weights = np.array([task_weights.get(t, 1.0) for t in tasks])
                task = tasks[int(rng.choice(len(tasks), p=weights / weights.sum()))]
            first = len(columns[ACTION])
            result = perform(env, agent, task, observation, on_step=record)
            observation = result.observation
            attempts.append((task, result.done_at is not None))
            ends.append(len(columns[ACTION]))
            # The observation after the completing step is the first that shows the task done.
            if result.done_at is not None:
                completed.append((first + result.done_at + 1, task))
        whole = sum(end <= length for end in ends)
        num_frames = ends[whole - 1] if whole else min(length, len(columns[ACTION]))
        attempts = attempts[:whole] if whole else attempts
        frames = {key: np.stack(values[:num_frames]) for key, values in columns.items()}
    finally:
        env.close()
    completed = [(end, task) for end, task in completed if end < num_frames]
    windows = []
    for end, task in completed:
        sentences = TRAIN_SENTENCES[task]
        sentence = sentences[int(rng.integers(len(sentences)))]
        windows.append(LanguageWindow(max(0, end - WINDOW_LENGTH + 1), end, task, sentence))
    return PlayEpisode(frames, windows, completed, attempts)


def play_episode_job(job: tuple) -> PlayEpisode:
    """`play_episode(*job)`, for process pools."""
    return play_episode(*job)


def play_statistics(scene: str = "D", episodes: int = 40, length: int = 800, seed: int = 0) -> dict:
    """The agent in play rather than from fresh start states: per task, attempts and the fraction whose
    oracle fired (a task starts wherever the last one left the scene), and completions per 100 frames,
    which bound the language windows per frame."""
    tally: dict[str, list[int]] = {}
    frames = completions = 0
    for episode_seed in tqdm(range(seed, seed + episodes), desc="play episodes"):
        episode = play_episode(scene, length, episode_seed, cameras=False)
        frames += episode.num_frames
        completions += len(episode.completed)
        for task, done in episode.attempts:
            counts = tally.setdefault(task, [0, 0])
            counts[0] += 1
            counts[1] += done
    per_task = {task: {"attempts": n, "rate": k / n} for task, (n, k) in sorted(tally.items())}
    attempts = sum(row["attempts"] for row in per_task.values())
    return {
        "frames": frames,
        "completions_per_100_frames": 100 * completions / frames,
        "attempts": attempts,
        "success": sum(k for _, k in tally.values()) / attempts,
        "per_task": per_task,
    }


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description="Success rate of the scripted play agent on each CALVIN task.")
    parser.add_argument("--trials", type=int, default=20, help="random start states per task")
    parser.add_argument(
        "--play-episodes",
        type=int,
        default=0,
        help="instead: success in N state-only play episodes of 800 frames, and completions per 100 frames",
    )
    parser.add_argument("--scene", choices=assets.SCENES, default="D")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--tasks", nargs="*", default=list(TASK_NAMES), help="a subset of the 34 tasks")
    args = parser.parse_args(argv)
    if args.trials < 1:
        parser.error("--trials must be at least 1")
    for task in args.tasks:
        if task not in TASK_NAMES:
            parser.error(f"unknown task {task!r}; valid tasks: {', '.join(TASK_NAMES)}")
    if args.play_episodes:
        stats = play_statistics(args.scene, args.play_episodes, seed=args.seed)
        width = max(map(len, stats["per_task"]))
        for task, row in stats["per_task"].items():
            print(f"{task:<{width}}  {row['rate']:6.1%} of {row['attempts']}")
        print(
            f"{stats['attempts']} attempts, {stats['success']:.1%} succeed; {stats['frames']} frames, "
            f"{stats['completions_per_100_frames']:.2f} completions per 100 frames"
        )
        return
    rates = success_rates(args.tasks, args.trials, args.scene, args.seed)
    width = max(map(len, rates))
    for task, rate in rates.items():
        print(f"{task:<{width}}  {rate:6.1%}")
    print(f"{'mean':<{width}}  {np.mean(list(rates.values())):6.1%}")


if __name__ == "__main__":
    main()
