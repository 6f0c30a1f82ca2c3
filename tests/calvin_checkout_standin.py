"""A stand-in calvin_env checkout written into a folder: calvin_env's file layout, config keys, link
and joint names, joint order and origins, with boxes for geometry (no calvin_env file is copied)."""

from __future__ import annotations

from pathlib import Path

import yaml

HALF_PI = 1.5707963267948966
# The Panda's kinematic chain (Franka's published joint origins), then the longer-finger robot's
# extra links in the order that gives calvin_env's ids: fingers 9 and 11, gripper camera 14, tcp 15.
ARM = (
    ("panda_joint1", "0 0 0.333", "0 0 0", -2.9671, 2.9671),
    ("panda_joint2", "0 0 0", f"-{HALF_PI} 0 0", -1.8326, 1.8326),
    ("panda_joint3", "0 -0.316 0", f"{HALF_PI} 0 0", -2.9671, 2.9671),
    ("panda_joint4", "0.0825 0 0", f"{HALF_PI} 0 0", -3.1416, 0.0),
    ("panda_joint5", "-0.0825 0.384 0", f"-{HALF_PI} 0 0", -2.9671, 2.9671),
    ("panda_joint6", "0 0 0", f"{HALF_PI} 0 0", -0.0873, 3.8223),
    ("panda_joint7", "0.088 0 0", f"{HALF_PI} 0 0", -2.9671, 2.9671),
)
FINGER_XYZ = "0 0 0.0584"
LEFT, RIGHT = ({"axis": axis, "upper": 0.04} for axis in ("0 1 0", "0 -1 0"))
NEUTRAL_JOINTS = [-1.21779206, 1.03987646, 2.11978261, -2.34205014, -0.87015947, 1.64119353, 0.55344866]


def _link(
    name: str,
    size: str | None = "0.05 0.05 0.05",
    mass: float = 1.0,
    rgba: str = "0.9 0.9 0.9 1",
    handle: tuple[str, str] | None = None,
) -> str:
    """A link of one box of `size`, and a second box (origin, size) as a handle if given."""
    shape = ""
    boxes = [] if size is None else [("0 0 0", size), *([handle] if handle else [])]
    for xyz, box in boxes:
        geometry = f'<origin xyz="{xyz}"/><geometry><box size="{box}"/></geometry>'
        shape += (
            f'<visual>{geometry}<material name="{name}_m"><color rgba="{rgba}"/>'
            f"</material></visual><collision>{geometry}</collision>"
        )
    inertia = '<inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/>'
    return f'<link name="{name}"><inertial><mass value="{mass}"/>{inertia}</inertial>{shape}</link>'


def _joint(name, kind, parent, child, xyz="0 0 0", rpy="0 0 0", axis="0 0 1", lower=0.0, upper=0.0) -> str:
    limit = f'<limit lower="{lower}" upper="{upper}" effort="100" velocity="2"/>' if kind != "fixed" else ""
    return (
        f'<joint name="{name}" type="{kind}"><parent link="{parent}"/><child link="{child}"/>'
        f'<origin xyz="{xyz}" rpy="{rpy}"/><axis xyz="{axis}"/>{limit}</joint>'
    )


def robot_urdf() -> str:
    parts = [_link("panda_link0", "0.1 0.1 0.1", 0.0)]
    for i, (name, xyz, rpy, lower, upper) in enumerate(ARM, start=1):
        parts.append(_link(f"panda_link{i}", "0.06 0.06 0.06"))
        parts.append(_joint(name, "revolute", f"panda_link{i - 1}", f"panda_link{i}", xyz, rpy, "0 0 1", lower, upper))
    parts += [
        _link("panda_link8", None, 0.01),
        _joint("panda_joint8", "fixed", "panda_link7", "panda_link8", "0 0 0.107"),
        _link("panda_hand", "0.04 0.18 0.06", 0.7),
        _joint("panda_hand_joint", "fixed", "panda_link8", "panda_hand", rpy="0 0 -0.785398163397"),
        _link("panda_leftfinger", "0.02 0.01 0.1", 0.1),
        _joint("panda_finger_joint1", "prismatic", "panda_hand", "panda_leftfinger", FINGER_XYZ, **LEFT),
        _link("finger_left_tip", None, 0.01),
        _joint("joint_finger_tip_left", "fixed", "panda_leftfinger", "finger_left_tip", "0 0.02 0.07"),
        _link("panda_rightfinger", "0.02 0.01 0.1", 0.1),
        _joint("panda_finger_joint2", "prismatic", "panda_hand", "panda_rightfinger", FINGER_XYZ, **RIGHT),
        _link("finger_right_tip", None, 0.01),
        _joint("joint_finger_tip_right", "fixed", "panda_rightfinger", "finger_right_tip", "0 -0.02 0.07"),
        _link("panda_grasptarget", None, 0.01),
        _joint("panda_grasptarget_hand", "fixed", "panda_hand", "panda_grasptarget", "0 0 0.105"),
        _link("gripper_cam", "0.08 0.025 0.01", 0.2),
        _joint("camera_joint", "fixed", "panda_hand", "gripper_cam", "-0.1 0 0", "1.3 0 -1.57"),
        _link("tcp", None, 0.00001),
        _joint("tcp_joint", "fixed", "panda_hand", "tcp", "0 0 0.14"),
    ]
    return '<?xml version="1.0"?><robot name="panda">' + "".join(parts) + "</robot>"


def table_urdf() -> str:
    """A desk in calvin_env's table frame before its 0.8 scaling, with calvin_env's joint order."""
    parts = [_link("base_link", "1.1 0.45 0.05", 0.0, "0.5 0.4 0.3 1")]
    movable = (
        ("button_link", "base__button", "prismatic", "0 -1 0", 0.025, "0.1 -0.15 0.6"),
        ("switch_link", "base__switch", "prismatic", "0 0 -1", 0.11, "0.4 0.1 0.62"),
        ("slide_link", "base__slide", "prismatic", "-1 0 0", 0.35, "0.0 0.0 0.7"),
        ("drawer_link", "base__drawer", "prismatic", "0 0 1", 0.275, "0.2 -0.1 0.4"),
    )
    # The door and the drawer have a handle 3 cm in front of their face.
    handles = {"slide_link": ("0 -0.04 0", "0.02 0.03 0.01"), "drawer_link": ("0 -0.04 0", "0.02 0.03 0.01")}
    for link, joint, kind, axis, upper, xyz in movable:
        parts.append(_link(link, "0.05 0.05 0.05", 0.2, handle=handles.get(link)))
        parts.append(_joint(joint, kind, "base_link", link, xyz, axis=axis, upper=upper))
    for link, joint, xyz in (
        ("led_link", "base__led", "-0.15 0.2 0.82"),
        ("light_link", "base__light", "0.4 0.17 0.82"),
        ("plank_link", "base__plank", "0 0.12 0.56"),
    ):
        parts.append(_link(link, "0.06 0.03 0.02", 0.1))
        parts.append(_joint(joint, "fixed", "base_link", link, xyz))
    return '<?xml version="1.0"?><robot name="table">' + "".join(parts) + "</robot>"


def block_urdf(color: str, size: str) -> str:
    contact = '<contact><lateral_friction value="0.7"/><spinning_friction value=".001"/></contact>'
    link = _link("base_link", size, 1.0).replace('<link name="base_link">', f'<link name="base_link">{contact}')
    return f'<?xml version="1.0"?><robot name="block_{color}">{link}</robot>'


def plane_urdf() -> str:
    return '<?xml version="1.0"?><robot name="plane">' + _link("planeLink", "4 4 0.02", 0.0) + "</robot>"


BLOCKS_D = (("red", "middle", "0.07 0.05 0.05"), ("blue", "small", "0.05 0.05 0.05"), ("pink", "big", "0.1 0.05 0.05"))


def scene_yaml(scene: str) -> dict:
    return {
        "data_path": "${data_path}",
        "global_scaling": 0.8,
        "robot_base_position": [-0.34, -0.46, 0.24],
        "robot_base_orientation": [0, 0, 0],
        "robot_initial_joint_positions": NEUTRAL_JOINTS,
        "surfaces": {"table": [[0.0, -0.15, 0.46], [0.35, -0.03, 0.46]]},
        "objects": {
            "fixed_objects": {
                "table": {
                    "file": f"calvin_table_{scene}/urdf/calvin_table_{scene}.urdf",
                    "initial_pos": [0, 0, 0],
                    "initial_orn": [0, 0, 0],
                    "joints": {"base__slide": {"initial_state": 0}, "base__drawer": {"initial_state": 0}},
                    "buttons": {"base__button": {"initial_state": 0, "effect": "led"}},
                    "switches": {"base__switch": {"initial_state": 0, "effect": "lightbulb"}},
                    "lights": {
                        "lightbulb": {"link": "light_link", "color": [1, 1, 0, 1]},
                        "led": {"link": "led_link", "color": [0, 1, 0, 1]},
                    },
                }
            },
            "movable_objects": {
                f"block_{color}": {
                    "file": f"blocks/block_{color}_{kind}.urdf",
                    "initial_pos": "any",
                    "initial_orn": "any",
                }
                for color, kind, _ in BLOCKS_D
            },
        },
    }


ROBOT_BASE_YAML = {
    "filename": "franka_panda/panda.urdf",
    "max_joint_force": 200.0,
    "gripper_force": 200,
    "arm_joint_ids": [0, 1, 2, 3, 4, 5, 6],
    "lower_joint_limits": [-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973],
    "upper_joint_limits": [2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973],
    "gripper_joint_ids": [9, 10],
    "gripper_joint_limits": [0, 0.04],
    "tcp_link_id": 13,
    "max_velocity": 2,
    "euler_obs": True,
}
ROBOT_LONGER_FINGER_YAML = {
    "defaults": ["panda"],
    "filename": "franka_panda/panda_longer_finger.urdf",
    "gripper_joint_ids": [9, 11],
    "tcp_link_id": 15,
}
STATIC_CAMERA_YAML = {
    "fov": 10,
    "aspect": 1,
    "nearval": 0.01,
    "farval": 10,
    "width": 200,
    "height": 200,
    "look_at": [-0.026242351159453392, -0.0302329882979393, 0.3920000493526459],
    "look_from": [2.871459009488717, -2.166602199425597, 2.555159848480571],
    "up_vector": [0.4041403970338857, 0.22629790978217404, 0.8862616969685161],
}
GRIPPER_CAMERA_YAML = {"fov": 75, "aspect": 1, "nearval": 0.01, "farval": 2, "width": 84, "height": 84}


def write_standin_checkout(root: Path, scenes: str = "D") -> Path:
    """Write the stand-in checkout under root and return root."""

    def write(relative: str, text: str):
        path = root / relative
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)

    for scene in scenes:
        write(f"conf/scene/calvin_scene_{scene}.yaml", yaml.safe_dump(scene_yaml(scene), sort_keys=False))
        write(f"data/calvin_table_{scene}/urdf/calvin_table_{scene}.urdf", table_urdf())
    write("conf/robot/panda.yaml", yaml.safe_dump(ROBOT_BASE_YAML, sort_keys=False))
    write("conf/robot/panda_longer_finger.yaml", yaml.safe_dump(ROBOT_LONGER_FINGER_YAML, sort_keys=False))
    write("conf/cameras/cameras/static.yaml", yaml.safe_dump(STATIC_CAMERA_YAML, sort_keys=False))
    write("conf/cameras/cameras/gripper.yaml", yaml.safe_dump(GRIPPER_CAMERA_YAML, sort_keys=False))
    write("conf/env/play_table_env.yaml", yaml.safe_dump({"seed": 0, "bullet_time_step": 240.0}, sort_keys=False))
    write("data/franka_panda/panda_longer_finger.urdf", robot_urdf())
    for color, kind, size in BLOCKS_D:
        write(f"data/blocks/block_{color}_{kind}.urdf", block_urdf(color, size))
    write("data/plane/plane.urdf", plane_urdf())
    return root
