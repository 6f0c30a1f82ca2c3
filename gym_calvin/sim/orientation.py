"""Tool orientations as rotation vectors: the continuous orientation of `action_mode="absolute_rotvec"`.

PyBullet's (and CALVIN's) Euler angles wrap at +-pi, and the hand's roll sits next to that seam: in
the play data it lies near +-pi in most frames and flips sign between neighbouring frames, so a
policy that regresses absolute Euler targets learns a mean of +pi and -pi that turns the hand over.
A rotation vector of the turn from CALVIN's neutral tool orientation is continuous over every
orientation less than half a turn from it (all but a few frames of play: RESULTS.md, "Action modes"), and small
turns map to small vectors, which is what a regression target wants.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

# CALVIN's neutral tool orientation, PyBullet Euler xyz (the tool pose of the neutral joints).
NEUTRAL_TOOL_EULER = (3.09045, -0.02909, 1.50014)
# PyBullet's Euler convention: roll about x, pitch about y, yaw about z, in the world frame.
_EULER_AXES = "xyz"
_NEUTRAL = Rotation.from_euler(_EULER_AXES, NEUTRAL_TOOL_EULER)


def rotvec_from_euler(euler: np.ndarray) -> np.ndarray:
    """Euler xyz (..., 3) -> the rotation vector (..., 3) that turns the neutral orientation into it,
    expressed in the neutral tool frame; its norm is the angle, at most pi."""
    euler = np.asarray(euler, dtype=np.float64)
    turn = _NEUTRAL.inv() * Rotation.from_euler(_EULER_AXES, euler.reshape(-1, 3))
    return turn.as_rotvec().reshape(euler.shape)


def euler_from_rotvec(rotvec: np.ndarray) -> np.ndarray:
    """The inverse of `rotvec_from_euler`: rotation vectors (..., 3) -> Euler xyz in [-pi, pi]."""
    rotvec = np.asarray(rotvec, dtype=np.float64)
    orientation = _NEUTRAL * Rotation.from_rotvec(rotvec.reshape(-1, 3))
    return orientation.as_euler(_EULER_AXES).reshape(rotvec.shape)
