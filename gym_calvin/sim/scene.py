"""The CALVIN tabletop in a PyBullet client: loading, joint dynamics, lights and `scene_obs`.

`scene_obs` (24) is CALVIN's (`gym_calvin.sim.scene_obs`).
"""

from __future__ import annotations

import functools
import weakref
from dataclasses import dataclass

import numpy as np

from gym_calvin.sim import assets
from gym_calvin.sim.bullet import pybullet
from gym_calvin.sim.desk_geometry import DeskGeometry
from gym_calvin.sim.robot import ROBOT_BASE
from gym_calvin.sim.scene_obs import BLOCK_DIM, BLOCKS_START, SCENE_OBS_DIM
from gym_calvin.sim.state import (
    BLOCK_COLORS,
    BUTTON,
    DESK,
    DRAWER,
    FLOOR,
    ROBOT,
    SHELF,
    SLIDE_DOOR,
    SWITCH,
    BlockState,
    SceneState,
)
from gym_calvin.sim.urdf import urdf_text, write_urdf

# calvin_env conf: physics at 240 Hz, control at 30 Hz, gravity -9.8.
PHYSICS_HZ = 240
CONTROL_HZ = 30
SUBSTEPS = PHYSICS_HZ // CONTROL_HZ
GRAVITY = -9.8
# calvin_env scene: slide, drawer and switch are held by velocity control (acts as friction),
# the button by position control towards 0 (springs back), all with this force.
JOINT_MOTOR_FORCE = 4.0
BLOCK_LATERAL_FRICTION = 0.7
BLOCK_SPINNING_FRICTION = 0.001
PARKING_HEIGHT = 5.0  # m, where blocks wait until a reset places them (our design)

JOINT_PARTS = (SLIDE_DOOR, DRAWER, BUTTON, SWITCH)  # order of the joints in scene_obs
LIGHTS = ("led", "lightbulb")

# Which link of the procedural desk counts as which contact part (state.py names).
_LINK_PARTS = {
    SHELF: SHELF,
    DRAWER: DRAWER,
    SLIDE_DOOR: SLIDE_DOOR,
    BUTTON: BUTTON,
    SWITCH: SWITCH,
    assets.LED_LINK: DESK,
    assets.BULB_LINK: DESK,
}
# calvin_env's button toggles the LED and its switch lights the bulb in these colours.
LIGHT_ON_RGBA = {"led": (0.0, 1.0, 0.0, 1.0), "lightbulb": (1.0, 1.0, 0.0, 1.0)}


CONTACT_DISTANCE = 1e-3  # m: closer than this counts as touching


class PhysicsClient:
    """A headless PyBullet client whose methods are PyBullet's functions bound to its id.

    Like pybullet_utils' BulletClient, but the bound functions are cached (cheaper per call) and
    the connection is closed by a finalizer, which also runs at interpreter exit without errors.
    """

    def __init__(self):
        self.id = pybullet.connect(pybullet.DIRECT)
        self._disconnect = weakref.finalize(self, pybullet.disconnect, physicsClientId=self.id)

    def __getattr__(self, name: str):
        function = getattr(pybullet, name)
        if not callable(function):
            return function
        bound = functools.partial(function, physicsClientId=self.id)
        setattr(self, name, bound)
        return bound

    def close(self):
        self._disconnect()


@dataclass(frozen=True)
class TabletopBodies:
    """The loaded bodies of one tabletop and which of their joints and links play which part."""

    desk: int
    ground: int
    blocks: dict[str, int]  # colour -> body, in the scene's scene_obs order
    joints: tuple[int, int, int, int]  # desk joints of JOINT_PARTS
    link_parts: dict[int, str]  # desk link (-1: its base) -> contact part
    lights: dict[str, int]  # "led" / "lightbulb" -> desk link
    light_on_rgba: dict[str, tuple[float, float, float, float]]
    geometry: DeskGeometry  # what the play agent plans with


def links_by_name(client, body: int) -> dict[str, int]:
    """A body's links by name (a joint's child link has the joint's index)."""
    return {client.getJointInfo(body, i)[12].decode(): i for i in range(client.getNumJoints(body))}


def joints_by_name(client, body: int) -> dict[str, int]:
    return {client.getJointInfo(body, i)[1].decode(): i for i in range(client.getNumJoints(body))}


def load_procedural_tabletop(client, scene: str) -> TabletopBodies:
    """Our procedural ground, desk and blocks of `scene` (`gym_calvin.sim.assets`)."""
    ground = client.loadURDF(write_urdf(urdf_text("ground", assets.ground_boxes(ROBOT_BASE))), useFixedBase=True)
    base, parts = assets.desk_parts(assets.get_layout(scene))
    desk = client.loadURDF(write_urdf(urdf_text("desk", base, parts)), useFixedBase=True)
    links = links_by_name(client, desk)
    blocks = {}
    for color in BLOCK_COLORS:
        box = assets.block_box(scene, color)
        uid = client.loadURDF(
            write_urdf(urdf_text(f"{color}_block", (box,), base_mass=assets.BLOCK_MASS)),
            basePosition=(0.0, 0.0, PARKING_HEIGHT + len(blocks)),
        )
        client.changeDynamics(uid, -1, lateralFriction=BLOCK_LATERAL_FRICTION, spinningFriction=BLOCK_SPINNING_FRICTION)
        blocks[color] = uid
    return TabletopBodies(
        desk=desk,
        ground=ground,
        blocks={color: blocks[color] for color in assets.block_order(scene)},
        joints=tuple(links[part] for part in JOINT_PARTS),
        link_parts={-1: DESK, **{links[name]: part for name, part in _LINK_PARTS.items()}},
        lights={"led": links[assets.LED_LINK], "lightbulb": links[assets.BULB_LINK]},
        light_on_rgba=LIGHT_ON_RGBA,
        geometry=DeskGeometry.from_layout(assets.get_layout(scene)),
    )


class TabletopScene:
    """Desk, ground and blocks of one CALVIN scene, plus the button/LED and switch/bulb logic.

    `bodies` are our procedural ones by default, or CALVIN's (`gym_calvin.sim.calvin_scene`)."""

    def __init__(
        self,
        client,
        scene: str,
        robot_uid: int,
        bodies: TabletopBodies | None = None,
        deterministic_pairs: bool = True,
    ):
        self._p = client
        self.scene = scene
        self.layout = assets.get_layout(scene)
        client.setTimeStep(1.0 / PHYSICS_HZ)
        client.setGravity(0.0, 0.0, GRAVITY)
        # The solver takes contact pairs in a fixed order, so that an outcome does not depend on the
        # order in which the broadphase found them. calvin_env asks for this too, but its own
        # resetSimulation then clears the flag, so CALVIN's scenes run without it (docs/calvin.md).
        client.setPhysicsEngineParameter(deterministicOverlappingPairs=int(deterministic_pairs))
        bodies = load_procedural_tabletop(client, scene) if bodies is None else bodies
        self.bodies = bodies
        self.geometry = bodies.geometry
        self.ground_uid = bodies.ground
        self.desk_uid = bodies.desk
        self.joint_indices = dict(zip(JOINT_PARTS, bodies.joints, strict=True))  # part -> desk joint index
        self._joint_index = bodies.joints
        for part in (SLIDE_DOOR, DRAWER, SWITCH):
            client.setJointMotorControl2(
                self.desk_uid,
                self.joint_indices[part],
                pybullet.VELOCITY_CONTROL,
                targetVelocity=0.0,
                force=JOINT_MOTOR_FORCE,
            )
        client.setJointMotorControl2(
            self.desk_uid,
            self.joint_indices[BUTTON],
            pybullet.POSITION_CONTROL,
            targetPosition=0.0,
            force=JOINT_MOTOR_FORCE,
        )
        # As calvin_env's button and switch: they act past the middle of their joint range.
        lower, upper = (np.array([client.getJointInfo(self.desk_uid, j)[k] for j in bodies.joints[2:]]) for k in (8, 9))
        self._press_threshold, self._switch_threshold = (lower + upper) / 2

        self.block_uids = {color: bodies.blocks[color] for color in BLOCK_COLORS}
        self._block_order_uids = tuple(bodies.blocks.values())
        self._parts = {(self.desk_uid, link): part for link, part in bodies.link_parts.items()}
        self._robot_uid = robot_uid
        self._body_parts = {self.ground_uid: FLOOR, robot_uid: ROBOT}
        self._body_parts.update({uid: f"{color}_block" for color, uid in self.block_uids.items()})

        self.led = 0
        self.lightbulb = 0
        self._button_pressed = False
        self._show_lights()

    def fixed_links(self) -> tuple[tuple[int, int], ...]:
        """The (body, link) pairs that never move nor change colour: the desk's body and the ground
        (of which only the robot's pedestal is drawn)."""
        return (self.desk_uid, -1), (self.ground_uid, -1)

    # --- lights -------------------------------------------------------------------------------

    def update_lights(self):
        """Run once per control step: LED toggles on a button press, the bulb follows the switch."""
        button, switch = (s[0] for s in self._p.getJointStates(self.desk_uid, self._joint_index[2:]))
        pressed = button > self._press_threshold
        led = self.led ^ 1 if pressed and not self._button_pressed else self.led
        self._button_pressed = pressed
        bulb = int(switch > self._switch_threshold)
        if (led, bulb) != (self.led, self.lightbulb):
            self.led, self.lightbulb = led, bulb
            self._show_lights()

    def _show_lights(self):
        for light in LIGHTS:
            on = getattr(self, light)
            rgba = self.bodies.light_on_rgba[light] if on else assets.LIGHT_OFF_RGBA
            self._p.changeVisualShape(self.desk_uid, self.bodies.lights[light], rgbaColor=rgba)

    # --- state --------------------------------------------------------------------------------

    def joint_upper_limits(self) -> np.ndarray:
        """Upper limits of the slide, drawer, button and switch joints (all lower limits are 0)."""
        return np.array([self._p.getJointInfo(self.desk_uid, j)[9] for j in self._joint_index])

    def joint_positions(self) -> list[float]:
        return [s[0] for s in self._p.getJointStates(self.desk_uid, self._joint_index)]

    def scene_obs(self) -> np.ndarray:
        """CALVIN's scene_obs (24) with the blocks in this scene's CALVIN order."""
        values = self.joint_positions() + [float(self.lightbulb), float(self.led)]
        for uid in self._block_order_uids:
            pos, orn = self._p.getBasePositionAndOrientation(uid)
            values.extend(pos)
            values.extend(self._p.getEulerFromQuaternion(orn))
        return np.array(values, dtype=np.float64)

    def set_scene_obs(self, scene_obs: np.ndarray):
        """Put joints, lights and blocks where `scene_obs` (24, CALVIN's order) says; blocks at rest."""
        scene_obs = np.asarray(scene_obs, dtype=np.float64)
        if scene_obs.shape != (SCENE_OBS_DIM,):
            raise ValueError(f"scene_obs must have shape ({SCENE_OBS_DIM},), got {scene_obs.shape}")
        if not np.all(np.isfinite(scene_obs)):
            raise ValueError(f"scene_obs must be finite, got {scene_obs}")
        for joint, q in zip(self._joint_index, scene_obs[:4].tolist(), strict=True):
            self._p.resetJointState(self.desk_uid, joint, q)
        self.lightbulb, self.led = int(scene_obs[4] > 0.5), int(scene_obs[5] > 0.5)
        self._button_pressed = scene_obs[2] > self._press_threshold
        self._show_lights()
        for i, uid in enumerate(self._block_order_uids):
            pose = scene_obs[BLOCKS_START + BLOCK_DIM * i : BLOCKS_START + BLOCK_DIM * (i + 1)].tolist()
            self._p.resetBasePositionAndOrientation(uid, pose[:3], self._p.getQuaternionFromEuler(pose[3:]))
            self._p.resetBaseVelocity(uid, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))

    def part_name(self, body: int, link: int) -> str:
        if body == self.desk_uid:
            return self._parts[(body, link)]
        return self._body_parts[body]

    def touching(self, uid: int) -> frozenset[str]:
        """What a body touches: parts within CONTACT_DISTANCE, by a geometric query, so that it holds
        right after a reset too (the solver's contact points exist only after a physics step)."""
        others = [self.desk_uid, *(body for body in self._body_parts if body != uid)]
        return frozenset(
            self.part_name(c[2], c[4])
            for other in others
            for c in self._p.getClosestPoints(bodyA=uid, bodyB=other, distance=CONTACT_DISTANCE)
        )

    def robot_contacts(self) -> frozenset[str]:
        """The bodies the robot touches within CONTACT_DISTANCE, one name per body (any desk link is
        DESK), as CALVIN's robot info lists the bodies of the robot's contact points. The robot's base
        resting on its procedural pedestal does not count: CALVIN's base stands on nothing (its
        cylinder is drawn only)."""
        others = [self.desk_uid, *(body for body in self._body_parts if body != self._robot_uid)]
        return frozenset(
            DESK if c[2] == self.desk_uid else self._body_parts[c[2]]
            for other in others
            for c in self._p.getClosestPoints(bodyA=self._robot_uid, bodyB=other, distance=CONTACT_DISTANCE)
            if not (c[2] == self.ground_uid and c[3] == -1)
        )

    def scene_state(self) -> SceneState:
        """Snapshot for the task oracles."""
        slider, drawer, button, switch = self.joint_positions()
        blocks = {}
        for color, uid in self.block_uids.items():
            pos, orn = self._p.getBasePositionAndOrientation(uid)
            lin_vel, ang_vel = self._p.getBaseVelocity(uid)
            blocks[color] = BlockState(
                pos=np.array(pos),
                euler=np.array(self._p.getEulerFromQuaternion(orn)),
                lin_vel=np.array(lin_vel),
                ang_vel=np.array(ang_vel),
                contacts=self.touching(uid),
            )
        return SceneState(
            slider=slider,
            drawer=drawer,
            button=button,
            switch=switch,
            lightbulb=self.lightbulb,
            led=self.led,
            blocks=blocks,
            robot_contacts=self.robot_contacts(),
        )
