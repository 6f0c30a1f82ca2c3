"""The play agent's motion primitives and CALVIN's relative actions.

`Hand` eases the tool from waypoint to waypoint at a random speed with a random ramp, adds a slowly
drifting offset in free space, pauses and grips; every primitive yields absolute actions (tool xyz,
Euler xyz, gripper). `rel_action` turns one into CALVIN's relative action, which is what the env
executes and what play data records. The env integrates relative actions into its IK target, so a
hand that is blocked (by a block under the fingers, a joint limit) would wind the target ever further
away until the arm folds into a pose it cannot leave; `bounded_step` keeps the target within a few
centimetres of the hand, as an operator lets go of a blocked motion.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from gym_calvin.env import CalvinEnv
from gym_calvin.play.scene_queries import SceneQueries, tool_yaw
from gym_calvin.sim.robot import REL_ORIENTATION_STEP, REL_POSITION_STEP, wrap_to_pi
from gym_calvin.sim.state import SLIDE_DOOR

# Our design unless marked otherwise: distances in metres, steps at CALVIN's 30 Hz.
OPEN, CLOSE = 1.0, -1.0
# Peak speeds of a move, kept under CALVIN's rel_actions limits of 0.02 m and 0.05 rad per step.
SPEED_RANGE = (0.011, 0.018)  # tool speed in free space, m/step
CONTACT_SPEED_RANGE = (0.005, 0.009)  # while pushing, pulling or sliding something
APPROACH_HEIGHT = (0.05, 0.10)  # above an object before descending to it, m
TURN_SPEED_RANGE = (0.03, 0.045)  # rad/step
RAMP_STEPS = (2, 4)  # a move speeds up and slows down over this many steps
PAUSE_RANGE = (0, 1)  # steps, between phases
GRIPPER_STEPS = (5, 8)  # steps to wait for the fingers to close or open (they take about 5)
DRIFT_DECAY = 0.9  # free-space offset: AR(1) decay per step
DRIFT_SIGMA = 0.0006  # and innovation, m
# Free moves pass the sliding door's handle at least this far in front of it or above it (the
# fingers of a tool leaning into the cabinet reach a few cm beyond the tool-centre point).
HANDLE_CLEARANCE = 0.06
# A free move from low in front of the desk (after opening the drawer, say) first rises to this
# height over the desk top: the straight line ran the arm into the open drawer, shutting it half way.
FRONT_RISE_CLEARANCE = 0.05
SETTLE_TOLERANCE = 0.006  # a waypoint counts as reached within this distance
SETTLE_MAX_STEPS = 15
# calvin_env's robot reaches far-off waypoints slowly (its IK's null-space pull): it gets this long.
LAGGING_SETTLE_MAX_STEPS = 45
# The tool yaw with the wrist joint (panda_joint7, +-2.9 rad) mid-range: the neutral arm has yaw 1.5
# at joint 0.553 (robot.py). Turns keep the yaw within pi of this instead of taking the short
# way round, which can run the wrist into its limit (the arm then gives up position to turn).
WRIST_YAW_CENTER = 0.947
# How far the env's IK target may lead the measured tool (per axis): well above what free moves
# need, small enough that a blocked hand cannot wind the target away (`bounded_step`).
MAX_TARGET_LEAD = 0.03  # m
MAX_TARGET_TURN_LEAD = 0.2  # rad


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


def wrist_turn(start: Rotation, end: Rotation) -> float:
    """The yaw change from `start` to `end` within WRIST_YAW_CENTER +- pi (0 unless the fingers
    close horizontally at both ends, where the yaw is defined)."""
    if max(abs(start.as_matrix()[2, 1]), abs(end.as_matrix()[2, 1])) > 0.5:
        return 0.0
    a, b = (WRIST_YAW_CENTER + wrap_to_pi(tool_yaw(r) - WRIST_YAW_CENTER) for r in (start, end))
    return float(b - a)


@dataclass
class Waypoint:
    pos: np.ndarray
    rotation: Rotation
    gripper: float


class Hand(SceneQueries):
    """The tool's motion primitives: moves eased from the last commanded waypoint (`cmd`), pauses,
    grips, each yielding absolute actions; a slowly drifting offset is added in free space."""

    def __init__(self, env: CalvinEnv, rng: np.random.Generator):
        super().__init__(env, rng)
        self.cmd: Waypoint | None = None
        self.drift = np.zeros(3)

    def measured(self) -> Waypoint:
        obs = self.env.robot_obs()
        return Waypoint(obs[:3].copy(), Rotation.from_euler("xyz", obs[3:6]), OPEN if obs[14] > 0 else CLOSE)

    def action(self, waypoint: Waypoint, drift: bool) -> np.ndarray:
        if drift:
            self.drift = DRIFT_DECAY * self.drift + self.rng.normal(0.0, DRIFT_SIGMA, 3)
        else:
            self.drift = DRIFT_DECAY * self.drift
        self.cmd = waypoint
        return np.r_[waypoint.pos + self.drift, waypoint.rotation.as_euler("xyz"), waypoint.gripper]

    def move(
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
        start = self.cmd
        rotation = start.rotation if rotation is None else rotation
        gripper = start.gripper if gripper is None else gripper
        pos = np.asarray(pos, dtype=float)
        if drift and detour:
            for find_via in (self.front_rise, self.handle_detour):
                via = find_via(start.pos, pos)
                if via is not None:
                    yield from self.move(via, rotation, gripper, speed_range, settle=False, detour=False)
                    start = self.cmd
        turn = wrist_turn(start.rotation, rotation)
        if abs(turn) > np.pi:  # the short way round passes the wrist's limit: go the long way
            halfway = Rotation.from_euler("z", turn / 2) * start.rotation
            yield from self.move(
                (start.pos + pos) / 2, halfway, gripper, speed_range, drift, settle=False, detour=False
            )
            start = self.cmd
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
            yield self.action(Waypoint(start.pos + s * (pos - start.pos), slerp(s), gripper), drift)
        if settle:
            for _ in range(LAGGING_SETTLE_MAX_STEPS if self.robot_lags else SETTLE_MAX_STEPS):
                if np.linalg.norm(self.env.robot_obs()[:3] - (pos + self.drift)) < SETTLE_TOLERANCE:
                    break
                yield self.action(self.cmd, drift=False)

    def front_rise(self, start: np.ndarray, end: np.ndarray) -> np.ndarray | None:
        """The point above `start` at FRONT_RISE_CLEARANCE over the desk top if `start` is in front
        of the desk below that height and `end` is not, else None."""
        height = self.geometry.desk_top_z + FRONT_RISE_CLEARANCE

        def low_in_front(point: np.ndarray) -> bool:
            return point[1] < self.geometry.desk_front_y and point[2] < height

        if not low_in_front(start) or low_in_front(end):
            return None
        return np.array([start[0], start[1], height])

    def handle_detour(self, start: np.ndarray, end: np.ndarray) -> np.ndarray | None:
        """A point in front of the door handle if the line from `start` to `end` passes the
        handle's x closer to it than HANDLE_CLEARANCE (in front of it and above it), else None."""
        handle, size = self.part_box(SLIDE_DOOR, self.geometry.door_handle)
        if not min(start[0], end[0]) < handle[0] < max(start[0], end[0]):
            return None
        at = start + (handle[0] - start[0]) / (end[0] - start[0]) * (end - start)
        front, top = handle[1] - size[1] / 2 - HANDLE_CLEARANCE, handle[2] + size[2] / 2 + HANDLE_CLEARANCE
        if at[1] < front or at[2] > top:
            return None
        return np.array([handle[0], front, at[2]])

    def pause(self, low: int = PAUSE_RANGE[0], high: int = PAUSE_RANGE[1]) -> Iterator[np.ndarray]:
        for _ in range(int(self.rng.integers(low, high + 1))):
            yield self.action(self.cmd, drift=False)

    def grip(self, gripper: float) -> Iterator[np.ndarray]:
        self.cmd = Waypoint(self.cmd.pos, self.cmd.rotation, gripper)
        yield from self.pause(*GRIPPER_STEPS)

    def retreat_up(self, height=(0.04, 0.09)) -> Iterator[np.ndarray]:
        up = self.cmd.pos + (0.0, 0.0, self.rng.uniform(*height))
        yield from self.move(up, settle=False)

    def nearer_grip(self, rotation: Rotation) -> Rotation:
        """`rotation` or the same grip with the hand turned half round its axis, whichever is the
        smaller turn from the commanded pose (a turn of nearly a full half turn towards a tilted
        grip ran the wrist into its limit, and the arm gave up position to turn)."""
        flipped = rotation * Rotation.from_euler("z", np.pi)
        current = self.cmd.rotation
        return min((rotation, flipped), key=lambda r: (r * current.inv()).magnitude())
