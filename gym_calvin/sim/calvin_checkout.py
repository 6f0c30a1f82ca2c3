"""A user's calvin_env checkout, read at run time: its scene, robot and camera configs and data files.

gym_calvin ships procedural look-alike scenes. With a checkout of calvin_env (the simulator CALVIN's
dataset was recorded in) it builds CALVIN's own scenes instead: the table URDFs with their meshes
and textures, the blocks, the plane and the Panda with the longer fingers, placed and configured as
calvin_env's YAML files say. Nothing of calvin_env is copied: every file is read from the checkout,
whose assets keep their own licence. docs/calvin.md says what the mode reproduces.

The files read (paths relative to the checkout's root):
- conf/scene/calvin_scene_<X>.yaml: the table's URDF and scaling, its joints, button, switch and
  lights, the blocks' URDFs in scene_obs order, the robot's base and neutral joints;
- conf/robot/panda.yaml and conf/robot/panda_longer_finger.yaml (the latter overriding the former):
  the robot's URDF, joint ids, tcp link, forces, speed and soft joint limits;
- conf/cameras/cameras/static.yaml and gripper.yaml: the two cameras;
- conf/env/play_table_env.yaml: the seed of the blocks' first poses;
- data/: the URDFs those name, and data/plane/plane.urdf.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import yaml

from gym_calvin.sim.state import BLOCK_COLORS

ENV_VAR = "CALVIN_ENV_PATH"  # the checkout used when no path is given explicitly
SCENE_FILE = "conf/scene/calvin_scene_{scene}.yaml"
ROBOT_FILES = ("conf/robot/panda.yaml", "conf/robot/panda_longer_finger.yaml")
CAMERA_FILE = "conf/cameras/cameras/{name}.yaml"
PLANE_FILE = "data/plane/plane.urdf"
ENV_FILE = "conf/env/play_table_env.yaml"


class CheckoutError(ValueError):
    """A calvin_env checkout lacks a file, or a file lacks a value gym_calvin needs."""


def resolve_checkout_path(path: str | os.PathLike | None) -> Path | None:
    """The checkout to build scenes from: `path`, else $CALVIN_ENV_PATH, else None (procedural)."""
    if path is None or str(path) == "":
        path = os.environ.get(ENV_VAR) or None
    if path is None:
        return None
    root = Path(path).expanduser().resolve()
    if not root.is_dir():
        raise CheckoutError(f"calvin_env checkout {str(path)!r} is not a directory")
    return root


def use_checkout_for_this_job(path: str | os.PathLike) -> Path:
    """Make every env this process and its children build use the checkout (sets $CALVIN_ENV_PATH):
    what the command-line jobs' `--calvin-env` does, so that lerobot-eval's workers inherit it."""
    root = resolve_checkout_path(path)
    if root is None:
        raise CheckoutError("--calvin-env needs a path")
    os.environ[ENV_VAR] = str(root)
    return root


@dataclass(frozen=True)
class TableConfig:
    urdf: Path
    position: tuple[float, float, float]
    orientation: tuple[float, float, float]  # Euler xyz
    scaling: float
    door_joints: tuple[str, str]  # slide, drawer (scene_obs order)
    button_joint: str
    switch_joint: str
    light_links: dict[str, str]  # "lightbulb" / "led" -> link name
    light_colors: dict[str, tuple[float, float, float, float]]  # the colour of each light when on


@dataclass(frozen=True)
class BlockConfig:
    color: str
    urdf: Path
    initial_pos: str | tuple[float, float, float]  # "any", a surface's name, or a position
    initial_orn: str | tuple[float, float, float]  # "any" or Euler xyz


@dataclass(frozen=True)
class RobotConfig:
    urdf: Path
    base_position: tuple[float, float, float]
    base_orientation: tuple[float, float, float]  # Euler xyz
    neutral_joints: tuple[float, ...]
    arm_joint_ids: tuple[int, ...]
    gripper_joint_ids: tuple[int, int]
    gripper_open: float  # per finger joint (gripper_joint_limits[1])
    tcp_link_id: int
    max_joint_force: float
    gripper_force: float
    max_velocity: float
    lower_limits: tuple[float, ...]  # soft limits the IK solution is clipped to
    upper_limits: tuple[float, ...]


@dataclass(frozen=True)
class CameraConfig:
    fov: float
    near: float
    far: float
    width: int
    height: int
    eye: tuple[float, float, float] | None = None  # static camera only
    target: tuple[float, float, float] | None = None
    up: tuple[float, float, float] | None = None


def _tuple(values) -> tuple[float, ...]:
    return tuple(float(v) for v in values)


class CalvinCheckout:
    """The files of one calvin_env checkout; every accessor names the file it could not read. Each
    YAML file is parsed once (an env reads them again at every reset, when it rebuilds its world)."""

    def __init__(self, root: str | os.PathLike):
        self.root = Path(root).expanduser().resolve()
        if not self.root.is_dir():
            raise CheckoutError(f"calvin_env checkout {str(root)!r} is not a directory")
        self._parsed: dict[str, dict] = {}

    def file(self, relative: str) -> Path:
        path = self.root / relative
        if not path.is_file():
            raise CheckoutError(f"calvin_env checkout {self.root} lacks {relative}")
        return path

    def _yaml(self, relative: str) -> dict:
        if relative not in self._parsed:
            self._parsed[relative] = self._parse(relative)
        return self._parsed[relative]

    def _parse(self, relative: str) -> dict:
        path = self.file(relative)
        try:
            data = yaml.safe_load(path.read_text())
        except yaml.YAMLError as error:
            raise CheckoutError(f"{path} is not valid YAML: {error}") from error
        if not isinstance(data, dict):
            raise CheckoutError(f"{path} does not hold a mapping")
        return data

    def _get(self, data: dict, relative: str, *keys: str):
        for key in keys:
            if not isinstance(data, dict) or key not in data:
                raise CheckoutError(f"{self.root / relative} has no {'.'.join(keys)}")
            data = data[key]
        return data

    def scene(self, scene: str) -> dict:
        return self._yaml(SCENE_FILE.format(scene=scene))

    def table(self, scene: str) -> TableConfig:
        relative = SCENE_FILE.format(scene=scene)
        config = self.scene(scene)
        table = self._get(config, relative, "objects", "fixed_objects", "table")
        lights = self._get(table, relative, "lights")
        names = {"lightbulb", "led"}
        if set(lights) != names:
            raise CheckoutError(f"{self.root / relative} must name the lights {sorted(names)}, got {sorted(lights)}")
        doors = tuple(self._get(table, relative, "joints"))
        (button,), (switch,) = self._one(table, relative, "buttons"), self._one(table, relative, "switches")
        if len(doors) != 2:
            raise CheckoutError(f"{self.root / relative} must name two table joints (slide, drawer), got {doors}")
        return TableConfig(
            urdf=self.file("data/" + self._get(table, relative, "file")),
            position=_tuple(self._get(table, relative, "initial_pos")),
            orientation=_tuple(self._get(table, relative, "initial_orn")),
            scaling=float(self._get(config, relative, "global_scaling")),
            door_joints=doors,
            button_joint=button,
            switch_joint=switch,
            light_links={name: self._get(lights, relative, name, "link") for name in names},
            light_colors={name: _tuple(self._get(lights, relative, name, "color")) for name in names},
        )

    def _one(self, table: dict, relative: str, key: str) -> tuple[str]:
        names = tuple(self._get(table, relative, key))
        if len(names) != 1:
            raise CheckoutError(f"{self.root / relative} must name one entry under {key}, got {names}")
        return names

    def blocks(self, scene: str) -> tuple[BlockConfig, ...]:
        """The blocks in the scene file's order, which is scene_obs's order."""
        relative = SCENE_FILE.format(scene=scene)
        config = self.scene(scene)
        movable = self._get(config, relative, "objects", "movable_objects")
        surfaces = self._get(config, relative, "surfaces")
        blocks = []
        for name, entry in movable.items():
            color = name.removeprefix("block_")
            if color not in BLOCK_COLORS:
                raise CheckoutError(f"{self.root / relative}: unknown movable object {name!r}")
            position, orientation = (self._get(entry, relative, key) for key in ("initial_pos", "initial_orn"))
            if isinstance(position, str) and position != "any" and position not in surfaces:
                raise CheckoutError(f"{self.root / relative}: {name}'s initial_pos {position!r} names no surface")
            if isinstance(orientation, str) and orientation != "any":
                raise CheckoutError(f"{self.root / relative}: {name}'s initial_orn must be 'any' or 3 angles")
            blocks.append(
                BlockConfig(
                    color=color,
                    urdf=self.file("data/" + self._get(entry, relative, "file")),
                    initial_pos=position if isinstance(position, str) else _tuple(position),
                    initial_orn=orientation if isinstance(orientation, str) else _tuple(orientation),
                )
            )
        if sorted(b.color for b in blocks) != sorted(BLOCK_COLORS):
            raise CheckoutError(f"{self.root / relative} must list one block of each colour {BLOCK_COLORS}")
        return tuple(blocks)

    def surfaces(self, scene: str) -> dict[str, tuple[tuple[float, ...], tuple[float, ...]]]:
        """The scene's block sampling boxes: name -> (low xyz, high xyz)."""
        surfaces = self._get(self.scene(scene), SCENE_FILE.format(scene=scene), "surfaces")
        return {name: (_tuple(low), _tuple(high)) for name, (low, high) in surfaces.items()}

    def env_seed(self) -> int:
        """The seed of calvin_env's env config: it seeds where the blocks are first loaded."""
        return int(self._get(self._yaml(ENV_FILE), ENV_FILE, "seed"))

    def robot(self, scene: str) -> RobotConfig:
        merged: dict = {}
        for relative in ROBOT_FILES:
            merged.update({k: v for k, v in self._yaml(relative).items() if k != "defaults"})
        relative = ROBOT_FILES[-1]
        scene_relative = SCENE_FILE.format(scene=scene)
        config = self.scene(scene)

        def get(key):
            return self._get(merged, relative, key)

        lower, upper = get("gripper_joint_limits")
        return RobotConfig(
            urdf=self.file("data/" + get("filename")),
            base_position=_tuple(self._get(config, scene_relative, "robot_base_position")),
            base_orientation=_tuple(self._get(config, scene_relative, "robot_base_orientation")),
            neutral_joints=_tuple(self._get(config, scene_relative, "robot_initial_joint_positions")),
            arm_joint_ids=tuple(int(i) for i in get("arm_joint_ids")),
            gripper_joint_ids=tuple(int(i) for i in get("gripper_joint_ids")),
            gripper_open=float(upper),
            tcp_link_id=int(get("tcp_link_id")),
            max_joint_force=float(get("max_joint_force")),
            gripper_force=float(get("gripper_force")),
            max_velocity=float(get("max_velocity")),
            lower_limits=_tuple(get("lower_joint_limits")),
            upper_limits=_tuple(get("upper_joint_limits")),
        )

    def camera(self, name: str) -> CameraConfig:
        relative = CAMERA_FILE.format(name=name)
        config = self._yaml(relative)

        def get(key):
            return self._get(config, relative, key)

        extra = {}
        if name == "static":
            extra = {"eye": _tuple(get("look_from")), "target": _tuple(get("look_at")), "up": _tuple(get("up_vector"))}
        return CameraConfig(
            fov=float(get("fov")),
            near=float(get("nearval")),
            far=float(get("farval")),
            width=int(get("width")),
            height=int(get("height")),
            **extra,
        )

    def plane(self) -> Path:
        return self.file(PLANE_FILE)
