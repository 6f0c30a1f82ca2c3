"""CALVIN's own scenes and robot, loaded from a user's calvin_env checkout (`sim.calvin_checkout`).

The bodies are loaded in calvin_env's order (robot, the robot's base cylinder, blocks, table,
plane) and the blocks first where calvin_env first loads them, so that body ids and the
broadphase's history, which sets the order contacts are solved in, are calvin_env's. The robot
follows calvin_env's: inverse kinematics on the tcp link with null-space bounds of +-7 for every
joint, the solution clipped to the configured soft limits, a gear constraint that keeps the two
fingers symmetric, finger motors limited to 1 m/s, relative targets whose Euler angles are not
wrapped, and robot_obs read from the tcp link's state as the last physics step left it. From the
same state and actions the two envs agree exactly (docs/calvin.md; BENCHMARKS.md, "CALVIN's own
scenes against calvin_env").
"""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np
from gymnasium.utils import seeding

from gym_calvin.sim import desk_geometry
from gym_calvin.sim.bullet import pybullet
from gym_calvin.sim.calvin_checkout import BlockConfig, CalvinCheckout, CheckoutError, RobotConfig, TableConfig
from gym_calvin.sim.robot import ARM_JOINT_NAMES, FINGER_JOINT_NAMES, PandaRobot
from gym_calvin.sim.scene import PhysicsClient, TabletopBodies, joints_by_name, links_by_name
from gym_calvin.sim.state import BUTTON, DESK, DRAWER, SHELF, SLIDE_DOOR, SWITCH

# calvin_env's table links and the contact parts they are (state.py names).
TABLE_LINK_PARTS = {
    "base_link": DESK,
    "plank_link": SHELF,
    "drawer_link": DRAWER,
    "slide_link": SLIDE_DOOR,
    "button_link": BUTTON,
    "switch_link": SWITCH,
    "led_link": DESK,
    "light_link": DESK,
}
MEASURED_PARTS = (SLIDE_DOOR, DRAWER, BUTTON, SWITCH, SHELF)  # the links desk_geometry measures
GRIPPER_CAMERA_LINK = "gripper_cam"
# calvin_env robot.py: the fingers' gear constraint and speed limit, the null-space IK's bounds.
FINGER_GEAR = {"gearRatio": -1, "erp": 0.1, "maxForce": 50}
FINGER_MAX_VELOCITY = 1.0
NULL_SPACE_BOUND = 7.0
# calvin_env robot.py add_base_cylinder: a white visual-only cylinder under the robot's base.
BASE_CYLINDER_RADIUS = 0.13
BASE_CYLINDER_BACK = 0.05  # m behind the base, along the base's yaw


def load_urdf(client, path, *args, **kwargs) -> int:
    """`client.loadURDF` of a checkout's file, naming the file if PyBullet cannot load it."""
    try:
        return client.loadURDF(str(path), *args, **kwargs)
    except pybullet.error as error:
        raise CheckoutError(f"PyBullet cannot load {path} of the calvin_env checkout: {error}") from error


class CalvinPanda(PandaRobot):
    """calvin_env's Panda with the longer fingers, configured by the checkout's robot YAMLs."""

    gripper_max_velocity = FINGER_MAX_VELOCITY
    wrap_target = False
    urdf_error = CheckoutError
    # IK on the tcp within null-space bounds: the tool lags a commanded path that turns the hand.
    lags_turning_paths = True

    def __init__(self, client, config: RobotConfig):
        self.config = config
        self.gripper_forces = (config.gripper_force / 100, config.gripper_force)  # calvin_env control_gripper
        super().__init__(client)

    @property
    def urdf_name(self) -> str:
        return str(self.config.urdf)

    def _load_body(self) -> int:
        config = self.config
        orientation = self._p.getQuaternionFromEuler(config.base_orientation)
        uid = load_urdf(self._p, config.urdf, config.base_position, orientation, useFixedBase=True)
        x, y, z = config.base_position
        yaw = config.base_orientation[2]
        cylinder = self._p.createVisualShape(
            pybullet.GEOM_CYLINDER,
            rgbaColor=(1.0, 1.0, 1.0, 1.0),
            radius=BASE_CYLINDER_RADIUS,
            length=z,
            visualFramePosition=(x - BASE_CYLINDER_BACK * np.cos(yaw), y - BASE_CYLINDER_BACK * np.sin(yaw), z / 2),
        )
        self._p.createMultiBody(baseVisualShapeIndex=cylinder)
        left, right = config.gripper_joint_ids
        gear = self._p.createConstraint(
            uid,
            left,
            uid,
            right,
            jointType=pybullet.JOINT_GEAR,
            jointAxis=(1, 0, 0),
            parentFramePosition=(0, 0, 0),
            childFramePosition=(0, 0, 0),
        )
        self._p.changeConstraint(gear, **FINGER_GEAR)
        return uid

    def _configure_limits(self, movable_info: list) -> None:
        config = self.config
        expected = dict(
            zip(config.arm_joint_ids + config.gripper_joint_ids, ARM_JOINT_NAMES + FINGER_JOINT_NAMES, strict=True)
        )
        wrong = {i: name for i, name in expected.items() if self._joints.get(name) != i}
        if wrong:
            raise CheckoutError(f"{config.urdf}: the robot YAML's joint ids do not name the joints {wrong}")
        if config.tcp_link_id not in self._links.values() or GRIPPER_CAMERA_LINK not in self._links:
            raise CheckoutError(
                f"{config.urdf} lacks the tcp link (id {config.tcp_link_id}) or the link {GRIPPER_CAMERA_LINK!r}"
            )
        self.tcp_link = config.tcp_link_id
        self.camera_link = self._links[GRIPPER_CAMERA_LINK]
        self.ik_link, self.ik_offset = self.tcp_link, None
        self.arm_force, self.arm_max_velocity = config.max_joint_force, config.max_velocity
        self.finger_open = config.gripper_open
        self.neutral_joints = config.neutral_joints
        n = len(movable_info)
        self._lower, self._upper, self._ranges = [-NULL_SPACE_BOUND] * n, [NULL_SPACE_BOUND] * n, [NULL_SPACE_BOUND] * n
        self._rest = list(config.neutral_joints) + [config.gripper_open] * 2
        self._arm_lower = np.array(config.lower_limits)
        self._arm_upper = np.array(config.upper_limits)

    def _hold_fingers(self, opening: float):
        """calvin_env holds the fingers at their reset opening with the closing force."""
        self._command_fingers(opening, self.config.gripper_force)

    def _tcp_pose(self):
        state = self._p.getLinkState(self.uid, self.tcp_link)
        return state[0], state[1]

    def _camera_pose(self):
        state = self._p.getLinkState(self.uid, self.camera_link)
        return state[0], state[1]


def block_load_poses(
    checkout: CalvinCheckout, scene: str, blocks: tuple[BlockConfig, ...] | None = None
) -> list[tuple[np.ndarray, tuple]]:
    """Where calvin_env first loads its blocks, before any reset: each in turn takes its configured
    position, or draws a surface ("any") and a position uniform in that surface's box, then its
    configured orientation or a yaw uniform in [-pi, pi], from the env's generator (Gymnasium's
    `np_random(seed)`, which is gym's). The broadphase keeps the order in which it first found
    contact pairs, and with it the solver's order: loading the blocks elsewhere changes how
    contacts resolve later on. `blocks`: `checkout.blocks(scene)` when the caller has them."""
    rng, _ = seeding.np_random(checkout.env_seed())
    surfaces = checkout.surfaces(scene)
    poses = []
    for block in checkout.blocks(scene) if blocks is None else blocks:
        position = block.initial_pos
        if isinstance(position, str):
            surface = rng.choice(list(surfaces)) if position == "any" else position
            position = rng.uniform(*surfaces[surface])
        euler = block.initial_orn if block.initial_orn != "any" else rng.uniform([0, 0, -np.pi], [0, 0, np.pi])
        poses.append((np.asarray(position, dtype=float), pybullet.getQuaternionFromEuler(euler)))
    return poses


def measure_table(table: TableConfig) -> desk_geometry.DeskGeometry:
    """The geometry the play agent plans with, measured on the table loaded alone into a client of
    its own (`desk_geometry.measure` changes the client's collision filters). Measured once per
    process for a table file as it is on disk: an env rebuilds its world at every reset."""
    stamp = table.urdf.stat().st_mtime_ns
    return _measure_table_file(table.urdf, stamp, table.position, table.orientation, table.scaling)


@functools.cache
def _measure_table_file(
    urdf: Path, stamp: int, position: tuple, orientation: tuple, scaling: float
) -> desk_geometry.DeskGeometry:
    client = PhysicsClient()
    try:
        desk = load_urdf(client, urdf, position, client.getQuaternionFromEuler(orientation), globalScaling=scaling)
        links = links_by_name(client, desk)
        parts = {part: links[name] for name, part in TABLE_LINK_PARTS.items() if part in MEASURED_PARTS}
        try:
            return desk_geometry.measure(client, desk, parts)
        except ValueError as error:
            raise CheckoutError(f"{urdf}: {error}") from error
    finally:
        client.close()


def load_calvin_tabletop(client, checkout: CalvinCheckout, scene: str) -> TabletopBodies:
    """CALVIN's blocks, table and plane of `scene`, loaded from the checkout in calvin_env's order."""
    table = checkout.table(scene)
    configs = checkout.blocks(scene)
    poses = block_load_poses(checkout, scene, configs)
    blocks = {
        block.color: load_urdf(client, block.urdf, position, orientation, globalScaling=table.scaling)
        for block, (position, orientation) in zip(configs, poses, strict=True)
    }
    orientation = client.getQuaternionFromEuler(table.orientation)
    desk = load_urdf(client, table.urdf, table.position, orientation, globalScaling=table.scaling)
    ground = load_urdf(client, checkout.plane())
    joints, links = joints_by_name(client, desk), links_by_name(client, desk)
    joint_names = (*table.door_joints, table.button_joint, table.switch_joint)
    missing = [name for name in joint_names if name not in joints]
    missing += [name for name in (*TABLE_LINK_PARTS, *table.light_links.values()) if name not in links]
    missing = [name for name in missing if name != "base_link"]
    if missing:
        raise CheckoutError(f"{table.urdf} lacks the joints or links {missing}")
    return TabletopBodies(
        desk=desk,
        ground=ground,
        blocks=blocks,
        joints=tuple(joints[name] for name in joint_names),
        link_parts={(-1 if name == "base_link" else links[name]): part for name, part in TABLE_LINK_PARTS.items()},
        lights={light: links[link] for light, link in table.light_links.items()},
        light_on_rgba=table.light_colors,
        geometry=measure_table(table),
    )
