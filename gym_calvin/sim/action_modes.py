"""The env's action modes, one table: what an action is in each, its bounds, its dataset column names,
and its conversions from and to the absolute tool pose with Euler angles (CALVIN's `actions`).

- "relative": CALVIN's rel_actions `[dx, dy, dz, droll, dpitch, dyaw, gripper]` in [-1, 1], steps
  added to the robot's internal target (`sim.robot`); a relative action depends on the measured
  pose too, so it has no conversion from an absolute pose alone.
- "absolute": CALVIN's actions `[x, y, z, roll, pitch, yaw, gripper]`, the target pose itself.
- "absolute_rotvec": `[x, y, z, rx, ry, rz, gripper]`, that target with its orientation as the
  rotation vector from the neutral tool orientation (`sim.orientation`: continuous where Euler angles
  wrap at +-pi, the form to learn absolute targets in).

The gripper opens for a positive value and closes otherwise, in every mode.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from gym_calvin.sim.orientation import euler_from_rotvec, rotvec_from_euler

ACTION_DIM = 7
_EULER_NAMES = ("euler_x", "euler_y", "euler_z")
# Bounds of absolute actions (our design): a box around the reachable part of the desk, down to
# the floor (the tool goes below the desk top inside the open drawer), and every orientation (a
# rotation vector's components lie in [-pi, pi] as Euler angles do).
_ABSOLUTE_LOW = (-0.6, -0.7, 0.0, -np.pi, -np.pi, -np.pi, -1.0)
_ABSOLUTE_HIGH = (0.6, 0.4, 1.0, np.pi, np.pi, np.pi, 1.0)


def _keep(pose: np.ndarray) -> np.ndarray:
    return pose


def _with_rotvec(pose: np.ndarray) -> np.ndarray:
    """Euler pose (..., 7) -> the same with the orientation as a rotation vector."""
    return np.concatenate([pose[..., :3], rotvec_from_euler(pose[..., 3:6]), pose[..., 6:]], axis=-1)


def _with_euler(action: np.ndarray) -> np.ndarray:
    """Rotation-vector pose (..., 7) -> the same with Euler angles."""
    return np.concatenate([action[..., :3], euler_from_rotvec(action[..., 3:6]), action[..., 6:]], axis=-1)


@dataclass(frozen=True)
class ActionMode:
    """One action mode: `names` are the dataset's `action` column names, `low`/`high` the bounds of
    the env's action space; `from_absolute` / `to_absolute` convert from and to the Euler pose
    (None for the relative mode)."""

    name: str
    names: tuple[str, ...]
    low: tuple[float, ...]
    high: tuple[float, ...]
    from_absolute_pose: Callable[[np.ndarray], np.ndarray] | None = None
    to_absolute_pose: Callable[[np.ndarray], np.ndarray] | None = None

    @property
    def is_relative(self) -> bool:
        return self.from_absolute_pose is None

    def from_absolute(self, pose: np.ndarray) -> np.ndarray:
        """An absolute Euler pose (..., 7: tool xyz, Euler xyz, gripper) as this mode's action, float32."""
        if self.from_absolute_pose is None:
            raise ValueError(
                f"no absolute form for action_mode {self.name!r} (a relative action depends on the measured "
                f"pose too); valid: {', '.join(m for m, mode in ACTION_MODES.items() if not mode.is_relative)}"
            )
        return self.from_absolute_pose(np.asarray(pose, dtype=np.float32)).astype(np.float32)

    def to_absolute(self, action: np.ndarray) -> np.ndarray:
        """This mode's absolute action (7) as the Euler pose the robot takes."""
        if self.to_absolute_pose is None:
            raise ValueError(f"action_mode {self.name!r} is relative: it has no absolute pose")
        return self.to_absolute_pose(np.asarray(action, dtype=np.float64))


ACTION_MODES: dict[str, ActionMode] = {
    mode.name: mode
    for mode in (
        ActionMode(
            "relative",
            names=("rel_x", "rel_y", "rel_z") + tuple(f"rel_{a}" for a in _EULER_NAMES) + ("gripper",),
            low=(-1.0,) * ACTION_DIM,
            high=(1.0,) * ACTION_DIM,
        ),
        ActionMode(
            "absolute",
            names=("tcp_x", "tcp_y", "tcp_z") + tuple(f"tcp_{a}" for a in _EULER_NAMES) + ("gripper",),
            low=_ABSOLUTE_LOW,
            high=_ABSOLUTE_HIGH,
            from_absolute_pose=_keep,
            to_absolute_pose=_keep,
        ),
        ActionMode(
            "absolute_rotvec",
            names=("tcp_x", "tcp_y", "tcp_z", "rotvec_x", "rotvec_y", "rotvec_z", "gripper"),
            low=_ABSOLUTE_LOW,
            high=_ABSOLUTE_HIGH,
            from_absolute_pose=_with_rotvec,
            to_absolute_pose=_with_euler,
        ),
    )
}


def get_action_mode(name: str) -> ActionMode:
    """The mode called `name`, or a ValueError that lists the valid ones."""
    if name not in ACTION_MODES:
        raise ValueError(f"Unknown action_mode {name!r}; valid values: {', '.join(ACTION_MODES)}")
    return ACTION_MODES[name]
