"""The CALVIN tabletop in a PyBullet client: loading, joint dynamics, lights and `scene_obs`.

`scene_obs` (24) is CALVIN's (`gym_calvin.sim.scene_obs`).
"""

from __future__ import annotations

import functools
import weakref

import numpy as np
import pybullet

from gym_calvin.sim import assets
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
LED_PRESS_THRESHOLD = 0.01  # a rising edge of the button joint past this toggles the LED
BULB_SWITCH_THRESHOLD = 0.044  # the bulb is on while the switch joint is above this
LED_ON_RGBA = (0.0, 1.0, 0.0, 1.0)
BULB_ON_RGBA = (1.0, 1.0, 0.0, 1.0)
BLOCK_LATERAL_FRICTION = 0.7
BLOCK_SPINNING_FRICTION = 0.001
PARKING_HEIGHT = 5.0  # m, where blocks wait until a reset places them (our design)

JOINT_PARTS = (SLIDE_DOOR, DRAWER, BUTTON, SWITCH)  # order of the joints in scene_obs

# Which desk link counts as which contact part (state.py names).
_LINK_PARTS = {
    "base": DESK,
    SHELF: SHELF,
    DRAWER: DRAWER,
    SLIDE_DOOR: SLIDE_DOOR,
    BUTTON: BUTTON,
    SWITCH: SWITCH,
    assets.LED_LINK: DESK,
    assets.BULB_LINK: DESK,
}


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


class TabletopScene:
    """Desk, ground and blocks of one CALVIN scene, plus the button/LED and switch/bulb logic."""

    def __init__(self, client, scene: str, robot_uid: int):
        self._p = client
        self.scene = scene
        self.layout = assets.get_layout(scene)
        client.setTimeStep(1.0 / PHYSICS_HZ)
        client.setGravity(0.0, 0.0, GRAVITY)
        # As calvin_env's play_table_env: the solver takes contact pairs in a fixed order, so a
        # reset's outcome does not depend on what the previous episode did.
        client.setPhysicsEngineParameter(deterministicOverlappingPairs=1)

        self.ground_uid = client.loadURDF(
            write_urdf(urdf_text("ground", assets.ground_boxes(ROBOT_BASE))), useFixedBase=True
        )
        base, parts = assets.desk_parts(self.layout)
        self.desk_uid = client.loadURDF(write_urdf(urdf_text("desk", base, parts)), useFixedBase=True)
        links = {
            client.getJointInfo(self.desk_uid, i)[12].decode(): i for i in range(client.getNumJoints(self.desk_uid))
        }
        self.joint_indices = {name: links[name] for name in JOINT_PARTS}  # part -> desk joint index
        self._joint_index = tuple(self.joint_indices.values())
        self._led_link = links[assets.LED_LINK]
        self._bulb_link = links[assets.BULB_LINK]
        for part in (SLIDE_DOOR, DRAWER, SWITCH):
            client.setJointMotorControl2(
                self.desk_uid, links[part], pybullet.VELOCITY_CONTROL, targetVelocity=0.0, force=JOINT_MOTOR_FORCE
            )
        client.setJointMotorControl2(
            self.desk_uid, links[BUTTON], pybullet.POSITION_CONTROL, targetPosition=0.0, force=JOINT_MOTOR_FORCE
        )

        self.block_uids: dict[str, int] = {}
        for color in BLOCK_COLORS:
            box = assets.block_box(scene, color)
            uid = client.loadURDF(
                write_urdf(urdf_text(f"{color}_block", (box,), base_mass=assets.BLOCK_MASS)),
                basePosition=(0.0, 0.0, PARKING_HEIGHT + len(self.block_uids)),
            )
            client.changeDynamics(
                uid, -1, lateralFriction=BLOCK_LATERAL_FRICTION, spinningFriction=BLOCK_SPINNING_FRICTION
            )
            self.block_uids[color] = uid
        self._block_order_uids = tuple(self.block_uids[c] for c in assets.block_order(scene))

        self._parts: dict[tuple[int, int], str] = {
            (self.desk_uid, -1 if name == "base" else links[name]): part for name, part in _LINK_PARTS.items()
        }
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
        pressed = button > LED_PRESS_THRESHOLD
        led = self.led ^ 1 if pressed and not self._button_pressed else self.led
        self._button_pressed = pressed
        bulb = int(switch > BULB_SWITCH_THRESHOLD)
        if (led, bulb) != (self.led, self.lightbulb):
            self.led, self.lightbulb = led, bulb
            self._show_lights()

    def _show_lights(self):
        self._p.changeVisualShape(
            self.desk_uid, self._led_link, rgbaColor=LED_ON_RGBA if self.led else assets.LIGHT_OFF_RGBA
        )
        self._p.changeVisualShape(
            self.desk_uid, self._bulb_link, rgbaColor=BULB_ON_RGBA if self.lightbulb else assets.LIGHT_OFF_RGBA
        )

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
        self._button_pressed = scene_obs[2] > LED_PRESS_THRESHOLD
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

    def scene_state(self) -> SceneState:
        """Snapshot for the task oracles."""
        slider, drawer, button, switch = self.joint_positions()
        blocks = {}
        for color, uid in self.block_uids.items():
            pos, orn = self._p.getBasePositionAndOrientation(uid)
            contacts = self.touching(uid)
            blocks[color] = BlockState(
                pos=np.array(pos),
                euler=np.array(self._p.getEulerFromQuaternion(orn)),
                lin_vel=np.array(self._p.getBaseVelocity(uid)[0]),
                contacts=contacts,
            )
        return SceneState(
            slider=slider,
            drawer=drawer,
            button=button,
            switch=switch,
            lightbulb=self.lightbulb,
            led=self.led,
            blocks=blocks,
        )
