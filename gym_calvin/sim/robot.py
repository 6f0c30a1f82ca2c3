"""The Franka Emika Panda of CALVIN: loading, inverse-kinematics control and `robot_obs`.

The arm is pybullet_data's Panda. Two changes are made to its URDF text when loading: the
visuals use the low-polygon collision meshes (the visual meshes hold ~100k triangles, which
would dominate CPU rendering), and each finger gets a box pad that lengthens it to CALVIN's
tool-centre point, 0.14 m from the hand (CALVIN uses longer fingers than the stock Panda).
"""

from __future__ import annotations

import os

import numpy as np
import pybullet_data

from gym_calvin.sim.bullet import pybullet
from gym_calvin.sim.urdf import write_urdf

# calvin_env conf/robot/panda_longer_finger.yaml and its URDF.
ROBOT_BASE = (-0.34, -0.46, 0.24)
NEUTRAL_JOINTS = (-1.21779206, 1.03987646, 2.11978261, -2.34205014, -0.87015947, 1.64119353, 0.55344866)
TCP_OFFSET = (0.0, 0.0, 0.14)  # tool-centre point in the hand frame
ARM_FORCE = 200.0
ARM_MAX_VELOCITY = 2.0
GRIPPER_OPEN_FORCE = 2.0
GRIPPER_CLOSE_FORCE = 200.0
FINGER_OPEN = 0.04  # per finger joint
GRIPPER_CAMERA_OFFSET = (-0.1, 0.0, 0.0)  # gripper camera in the hand frame
GRIPPER_CAMERA_RPY = (1.3, 0.0, -1.57)
# Relative actions in [-1, 1] scale to these steps per control step (calvin_env robot.py).
REL_POSITION_STEP = 0.02
REL_ORIENTATION_STEP = 0.05

ARM_JOINT_NAMES = tuple(f"panda_joint{i}" for i in range(1, 8))
FINGER_JOINT_NAMES = ("panda_finger_joint1", "panda_finger_joint2")
HAND_LINK_NAME = "panda_hand"

# Our design: a pad on the inner face of each finger reaching 0.16 m from the hand.
_FINGER_PAD = (
    '<visual><origin xyz="0 0.005 0.07" rpy="{rpy}"/><geometry><box size="0.021 0.01 0.06"/></geometry>'
    '<material name="pad"><color rgba="0.15 0.15 0.15 1"/></material></visual>'
    '<collision><origin xyz="0 0.005 0.07" rpy="{rpy}"/><geometry><box size="0.021 0.01 0.06"/></geometry></collision>'
)


def panda_urdf_text() -> str:
    """pybullet_data's Panda with low-polygon visuals, absolute mesh paths and longer fingers."""
    folder = os.path.join(pybullet_data.getDataPath(), "franka_panda")
    with open(os.path.join(folder, "panda.urdf")) as f:
        text = f.read()
    text = text.replace("package://meshes/visual/", "package://meshes/collision/")
    text = text.replace("package://meshes/", os.path.join(folder, "meshes") + "/")
    for finger, rpy in (("panda_leftfinger", "0 0 0"), ("panda_rightfinger", "0 0 3.14159265359")):
        tag = f'<link name="{finger}">'
        if tag not in text:
            raise RuntimeError(f"pybullet_data's panda.urdf has no link {finger!r}; cannot add finger pads")
        text = text.replace(tag, tag + _FINGER_PAD.format(rpy=rpy))
    return text


def wrap_to_pi(angles: np.ndarray) -> np.ndarray:
    return (np.asarray(angles) + np.pi) % (2 * np.pi) - np.pi


class PandaRobot:
    """The arm in one PyBullet client, driven towards a tool-centre-point target pose."""

    # Motors: the arm's force and speed limit; the fingers' open opening (per finger), (open, close)
    # force and speed limit (None: PyBullet's default). The IK solves for `ik_link` placed so that the
    # tool-centre point sits at `ik_offset` in its frame (None: the IK link is the tool-centre point).
    arm_force = ARM_FORCE
    arm_max_velocity = ARM_MAX_VELOCITY
    finger_open = FINGER_OPEN
    gripper_forces = (GRIPPER_OPEN_FORCE, GRIPPER_CLOSE_FORCE)
    gripper_max_velocity: float | None = None
    ik_offset: tuple[float, float, float] | None = TCP_OFFSET
    # Relative actions' target Euler angles wrapped to [-pi, pi] (the same orientation either way;
    # calvin_env lets them run, and a wrap rounds them).
    wrap_target = True
    neutral_joints = NEUTRAL_JOINTS
    urdf_error: type[Exception] = RuntimeError  # raised for a URDF without the Panda's joints and links
    lags_turning_paths = False  # whether the tool falls behind a commanded path that turns the hand
    urdf_name = "our Panda"

    def __init__(self, client):
        self._p = client
        self.uid = self._load_body()
        joints = {client.getJointInfo(self.uid, i)[1].decode(): i for i in range(client.getNumJoints(self.uid))}
        links = {client.getJointInfo(self.uid, i)[12].decode(): i for i in range(client.getNumJoints(self.uid))}
        self._joints, self._links = joints, links
        missing = [name for name in (*ARM_JOINT_NAMES, *FINGER_JOINT_NAMES) if name not in joints]
        missing += [name for name in (HAND_LINK_NAME,) if name not in links]
        if missing:
            raise self.urdf_error(f"{self.urdf_name}: the Panda URDF has no joint or link named {missing}")
        self.arm_joints = tuple(joints[name] for name in ARM_JOINT_NAMES)
        self.finger_joints = tuple(joints[name] for name in FINGER_JOINT_NAMES)
        self.hand_link = links[HAND_LINK_NAME]
        self.ik_link = self.hand_link
        # The null-space IK wants bounds and rest poses for every movable joint (arm, then fingers).
        movable = [
            i
            for i in range(client.getNumJoints(self.uid))
            if client.getJointInfo(self.uid, i)[2] != pybullet.JOINT_FIXED
        ]
        if tuple(movable) != self.arm_joints + self.finger_joints:
            raise RuntimeError(f"Unexpected movable joints in the Panda URDF: {movable}")
        self._configure_limits([client.getJointInfo(self.uid, i) for i in movable])
        self._camera_orn = client.getQuaternionFromEuler(GRIPPER_CAMERA_RPY)
        self.target_pos = np.zeros(3)
        self.target_euler = np.zeros(3)
        self.gripper_action = 1
        self.reset()

    def _load_body(self) -> int:
        return self._p.loadURDF(write_urdf(panda_urdf_text()), ROBOT_BASE, useFixedBase=True)

    def _configure_limits(self, movable_info: list) -> None:
        """The IK's null-space bounds and rest pose (arm, then fingers) and the arm's clip limits:
        the URDF's limits."""
        self._lower = [j[8] for j in movable_info]
        self._upper = [j[9] for j in movable_info]
        self._ranges = [hi - lo for lo, hi in zip(self._lower, self._upper, strict=True)]
        self._rest = list(NEUTRAL_JOINTS) + [FINGER_OPEN, FINGER_OPEN]
        self._arm_lower = np.array(self._lower[:7])
        self._arm_upper = np.array(self._upper[:7])

    @property
    def arm_joint_limits(self) -> tuple[np.ndarray, np.ndarray]:
        return self._arm_lower.copy(), self._arm_upper.copy()

    def reset(self, arm_joints=None, gripper_opening: float | None = None, gripper_action: int = 1):
        """Put the arm at `arm_joints` (7; the neutral pose by default) and the fingers at
        `gripper_opening` (their sum; open by default), and hold them there; the target becomes the
        measured pose."""
        arm_joints = self.neutral_joints if arm_joints is None else arm_joints
        gripper_opening = 2 * self.finger_open if gripper_opening is None else float(gripper_opening)
        for joint, q in zip(self.arm_joints, arm_joints, strict=True):
            self._p.resetJointState(self.uid, joint, float(q))
        for joint in self.finger_joints:
            self._p.resetJointState(self.uid, joint, gripper_opening / 2)
        self.gripper_action = 1 if gripper_action > 0 else -1
        self.target_pos, self.target_euler = self.tool_pose()
        self._command_joints(np.asarray(arm_joints, dtype=float))
        self._hold_fingers(gripper_opening / 2)

    def _hold_fingers(self, opening: float):
        """The fingers' motors right after a reset: the gripper command's."""
        self._command_gripper()

    def tool_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """Measured tool-centre point: world xyz and PyBullet Euler xyz."""
        pos, orn = self._tcp_pose()
        return np.array(pos), np.array(self._p.getEulerFromQuaternion(orn))

    def _hand_pose(self):
        state = self._p.getLinkState(self.uid, self.hand_link, computeForwardKinematics=True)
        return state[4], state[5]  # URDF link frame

    def _tcp_pose(self):
        hand_pos, hand_orn = self._hand_pose()
        return self._p.multiplyTransforms(hand_pos, hand_orn, TCP_OFFSET, (0.0, 0.0, 0.0, 1.0))

    def apply_relative(self, action: np.ndarray):
        """Move the target by action[:6] * (0.02 m, 0.05 rad); action[6] > 0 opens the gripper."""
        self.target_pos = self.target_pos + action[:3] * REL_POSITION_STEP
        euler = self.target_euler + action[3:6] * REL_ORIENTATION_STEP
        self.target_euler = wrap_to_pi(euler) if self.wrap_target else euler
        self._drive(action[6])

    def apply_absolute(self, action: np.ndarray):
        """Set the target to tool xyz action[:3] and Euler xyz action[3:6]; action[6] > 0 opens."""
        self.target_pos = np.array(action[:3], dtype=float)
        self.target_euler = wrap_to_pi(np.array(action[3:6], dtype=float))
        self._drive(action[6])

    def _drive(self, gripper: float):
        orn = self._p.getQuaternionFromEuler(self.target_euler.tolist())
        self._command_joints(self.solve_ik(self.target_pos.tolist(), orn))
        self.gripper_action = 1 if gripper > 0 else -1
        self._command_gripper()

    def solve_ik(self, tcp_pos, tcp_orn) -> np.ndarray:
        """Arm joints (7) that put the tool-centre point at the pose, clipped to the joint limits."""
        link_pos = tcp_pos
        if self.ik_offset is not None:  # (PyBullet's multiplyTransforms rounds to float32)
            link_pos, _ = self._p.multiplyTransforms(
                tcp_pos, tcp_orn, [-v for v in self.ik_offset], (0.0, 0.0, 0.0, 1.0)
            )
        solution = self._p.calculateInverseKinematics(
            self.uid,
            self.ik_link,
            link_pos,
            tcp_orn,
            lowerLimits=self._lower,
            upperLimits=self._upper,
            jointRanges=self._ranges,
            restPoses=self._rest,
        )
        return np.clip(solution[:7], self._arm_lower, self._arm_upper)

    def _command_joints(self, arm_joints: np.ndarray):
        for joint, q in zip(self.arm_joints, arm_joints.tolist(), strict=True):
            self._p.setJointMotorControl2(
                self.uid,
                joint,
                pybullet.POSITION_CONTROL,
                targetPosition=q,
                force=self.arm_force,
                maxVelocity=self.arm_max_velocity,
            )

    def _command_gripper(self):
        opening = self.finger_open if self.gripper_action > 0 else 0.0
        force = self.gripper_forces[0] if self.gripper_action > 0 else self.gripper_forces[1]
        self._command_fingers(opening, force)

    def _command_fingers(self, opening: float, force: float):
        speed = {} if self.gripper_max_velocity is None else {"maxVelocity": self.gripper_max_velocity}
        for joint in self.finger_joints:
            self._p.setJointMotorControl2(
                self.uid, joint, pybullet.POSITION_CONTROL, targetPosition=opening, force=force, **speed
            )

    def robot_obs(self) -> np.ndarray:
        """CALVIN's robot_obs (15): tool xyz, tool Euler, gripper opening, 7 joints, gripper action."""
        pos, orn = self._tcp_pose()
        states = self._p.getJointStates(self.uid, self.arm_joints + self.finger_joints)
        q = [s[0] for s in states]
        return np.array(
            [*pos, *self._p.getEulerFromQuaternion(orn), q[7] + q[8], *q[:7], self.gripper_action], dtype=np.float64
        )

    def _camera_pose(self):
        hand_pos, hand_orn = self._hand_pose()
        return self._p.multiplyTransforms(hand_pos, hand_orn, GRIPPER_CAMERA_OFFSET, self._camera_orn)

    def gripper_camera_view(self) -> list[float]:
        """View matrix of the hand camera: it looks along its link's y axis with up = -z."""
        eye, orn = self._camera_pose()
        m = self._p.getMatrixFromQuaternion(orn)  # row-major 3x3
        target = (eye[0] + m[1], eye[1] + m[4], eye[2] + m[7])
        return self._p.computeViewMatrix(eye, target, (-m[2], -m[5], -m[8]))
