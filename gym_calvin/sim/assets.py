"""Procedural assets of the CALVIN tabletop: the desk of each scene A-D, the blocks and the ground.

Everything is built from boxes (12 triangles each) so that PyBullet's CPU renderer stays fast.
Coordinates are world coordinates in metres (the desk stands at the origin with identity
orientation) and every moving part is described at joint position 0. The figures are CALVIN's
(mees/calvin_env, measured after its global scaling of 0.8) unless marked as our own design.
"""

from __future__ import annotations

from dataclasses import dataclass

from gym_calvin.sim.state import BLOCK_COLORS, BUTTON, DRAWER, SHELF, SLIDE_DOOR, SWITCH

Vec3 = tuple[float, float, float]
RGBA = tuple[float, float, float, float]

# Desk (calvin_env tables): box x +-0.441, y +-0.181, top at z = 0.44.
DESK_HALF_X = 0.441
DESK_HALF_Y = 0.181
DESK_TOP_Z = 0.44
DESK_TOP_THICKNESS = 0.03  # our design
SHELF_TOP_Z = 0.441  # the plank inside the sliding cabinet
CABINET_TOP_Z = 0.645  # LED strip and lightbulb stand on it
DRAWER_Z = (0.295, 0.405)
DRAWER_FLOOR_TOP_Z = 0.342
DRAWER_WIDTH = 0.45
DRAWER_CENTER_Y = -0.10  # the drawer box's centre y at joint 0 (calvin_table_D drawer_link mesh bounds)
DOOR_Z = (0.425, 0.685)
DOOR_Y = (0.0, 0.02)  # our design: the sliding door runs in front of the cabinet
BUTTON_TOP_Z = 0.487
BUTTON_FOOTPRINT = 0.07
BUTTON_Y = -0.12
LED_Y, LED_Z = 0.16, (0.645, 0.667)
BULB_Y, BULB_Z = 0.13, (0.645, 0.70)

# Joint limits (lower limit 0 for all) and masses of the moving parts (calvin_env tables).
DRAWER_UPPER = 0.22
BUTTON_UPPER = 0.02
SWITCH_UPPER = 0.088
SWITCH_AXIS = (0.0, 0.5, 0.866)  # up and back
DRAWER_MASS = 4.23
DOOR_MASS = 1.54
BUTTON_MASS = 0.154
SWITCH_MASS = 0.239

# Blocks (calvin_env block URDFs): edge lengths x, y, z.
BLOCK_SIZES = {
    "small": (0.04, 0.04, 0.04),
    "middle": (0.056, 0.04, 0.04),
    "big": (0.08, 0.04, 0.04),
}
BLOCK_MASS = 1.0
BLOCK_HEIGHT = 0.04  # every block is 4 cm tall

# Colours: our own choice, matching the look described for each CALVIN scene.
BLOCK_RGBA = {"red": (0.85, 0.1, 0.1, 1.0), "blue": (0.1, 0.25, 0.85, 1.0), "pink": (0.95, 0.45, 0.7, 1.0)}
MAHOGANY = (0.4, 0.17, 0.1, 1.0)
HANDLE_RGBA = (0.22, 0.22, 0.24, 1.0)
BUTTON_RGBA = (0.05, 0.05, 0.05, 1.0)
SWITCH_RGBA = (0.55, 0.55, 0.55, 1.0)
LIGHT_OFF_RGBA = (1.0, 1.0, 1.0, 1.0)
FLOOR_RGBA = (0.62, 0.62, 0.6, 1.0)
PEDESTAL_RGBA = (0.25, 0.25, 0.27, 1.0)


@dataclass(frozen=True)
class SceneLayout:
    """Where the parts of one CALVIN scene sit (x coordinates unless said otherwise)."""

    slide_upper: float  # sliding door joint limit
    button_xy: tuple[float, float]
    switch_xyz: Vec3
    led_x: float
    bulb_x: float
    door_x: tuple[float, float]  # x-span of the sliding door at joint 0
    shelf_x: tuple[float, float]  # x-span of the plank inside the cabinet
    drawer_x: float  # drawer centre
    block_sizes: dict[str, str]  # colour -> key of BLOCK_SIZES
    block_order: tuple[str, str, str]  # the blocks' order in CALVIN's scene_obs (the scene's movable objects)
    # Block sampling surfaces (calvin_env conf/scene/calvin_scene_<X>.yaml `surfaces`):
    # name -> ((x_min, x_max), (y_min, y_max)), at the block-centre height z 0.46.
    surfaces: dict[str, tuple[tuple[float, float], tuple[float, float]]]
    desk_rgba: RGBA
    front_rgba: RGBA  # drawer and sliding door


LAYOUTS = {
    "A": SceneLayout(
        slide_upper=0.28,
        button_xy=(-0.28, BUTTON_Y),
        switch_xyz=(0.30, 0.061, 0.495),
        led_x=-0.28,
        bulb_x=0.30,
        door_x=(-0.105, 0.185),
        shelf_x=(-0.364, 0.164),
        drawer_x=0.10,
        block_sizes={"red": "middle", "blue": "big", "pink": "small"},
        block_order=("pink", "blue", "red"),
        surfaces={
            "table": ((-0.2, 0.35), (-0.15, -0.03)),
            "slider_left": ((-0.32, -0.16), (0.05, 0.12)),
            "slider_right": ((-0.05, 0.13), (0.05, 0.12)),
        },
        desk_rgba=(0.3, 0.12, 0.07, 1.0),  # dark mahogany
        front_rgba=(0.3, 0.12, 0.07, 1.0),
    ),
    "B": SceneLayout(
        slide_upper=0.304,
        button_xy=(0.28, BUTTON_Y),
        switch_xyz=(-0.32, 0.061, 0.495),
        led_x=0.28,
        bulb_x=-0.32,
        door_x=(0.083, 0.373),
        shelf_x=(-0.184, 0.344),
        drawer_x=0.18,
        block_sizes={"red": "small", "blue": "big", "pink": "middle"},
        block_order=("red", "blue", "pink"),
        surfaces={
            "table": ((-0.35, 0.15), (-0.15, -0.03)),
            "slider_left": ((-0.12, 0.06), (0.05, 0.12)),
            "slider_right": ((0.15, 0.33), (0.05, 0.12)),
        },
        desk_rgba=(0.87, 0.76, 0.58, 1.0),  # pale wood
        front_rgba=(0.87, 0.76, 0.58, 1.0),
    ),
    "C": SceneLayout(
        slide_upper=0.24,
        button_xy=(-0.12, BUTTON_Y),
        switch_xyz=(-0.32, 0.061, 0.495),
        led_x=-0.12,
        bulb_x=-0.32,
        door_x=(0.055, 0.345),
        shelf_x=(-0.184, 0.344),
        drawer_x=0.10,
        block_sizes={"red": "big", "blue": "small", "pink": "middle"},
        block_order=("blue", "red", "pink"),
        surfaces={
            "table": ((0.0, 0.35), (-0.15, -0.03)),
            "slider_left": ((-0.12, 0.06), (0.05, 0.12)),
            "slider_right": ((0.15, 0.30), (0.05, 0.12)),
        },
        desk_rgba=(0.72, 0.55, 0.33, 1.0),  # oak
        front_rgba=MAHOGANY,
    ),
    "D": SceneLayout(
        slide_upper=0.28,
        button_xy=(-0.12, BUTTON_Y),
        switch_xyz=(0.30, 0.061, 0.495),
        led_x=-0.12,
        bulb_x=0.30,
        door_x=(-0.105, 0.185),
        shelf_x=(-0.364, 0.164),
        drawer_x=0.18,
        block_sizes={"red": "middle", "blue": "small", "pink": "big"},
        block_order=("red", "blue", "pink"),
        surfaces={
            "table": ((0.0, 0.35), (-0.15, -0.03)),
            "slider_left": ((-0.32, -0.16), (0.05, 0.12)),
            "slider_right": ((-0.05, 0.13), (0.05, 0.12)),
        },
        desk_rgba=(0.5, 0.45, 0.4, 1.0),  # greyish-brown wood
        front_rgba=(0.5, 0.45, 0.4, 1.0),
    ),
}

SCENES = tuple(LAYOUTS)


def get_layout(scene: str) -> SceneLayout:
    if scene not in LAYOUTS:
        raise ValueError(f"Unknown CALVIN scene {scene!r}; valid scenes: {', '.join(SCENES)}")
    return LAYOUTS[scene]


def block_order(scene: str) -> tuple[str, str, str]:
    """The colours of the three blocks in the order CALVIN's scene_obs lists them in `scene`."""
    return get_layout(scene).block_order


@dataclass(frozen=True)
class Box:
    center: Vec3
    size: Vec3  # full edge lengths
    rgba: RGBA
    rpy: Vec3 = (0.0, 0.0, 0.0)
    visible: bool = True  # False: collision only (saves rendering time)


def box_between(lo: Vec3, hi: Vec3, rgba: RGBA, visible: bool = True) -> Box:
    """The axis-aligned box with corners `lo` and `hi`."""
    return Box(
        center=tuple((a + b) / 2 for a, b in zip(lo, hi, strict=True)),
        size=tuple(b - a for a, b in zip(lo, hi, strict=True)),
        rgba=rgba,
        visible=visible,
    )


@dataclass(frozen=True)
class Part:
    """One link of a body. `axis` None means the link is fixed to the body's base."""

    name: str
    boxes: tuple[Box, ...]
    axis: Vec3 | None = None
    upper: float = 0.0
    mass: float = 0.0


# Link names of the desk's parts; the env maps contacts with them to the names in state.py.
LED_LINK = "led"
BULB_LINK = "lightbulb"


def desk_parts(layout: SceneLayout) -> tuple[tuple[Box, ...], tuple[Part, ...]]:
    """The desk's fixed boxes and its links (moving parts, shelf and the two lights)."""
    wood, front = layout.desk_rgba, layout.front_rgba
    top_lo = DESK_TOP_Z - DESK_TOP_THICKNESS
    shelf_lo, shelf_hi = layout.shelf_x
    wall = 0.02  # our design: thickness of the cabinet walls
    cab_lo, cab_hi = shelf_lo - wall, shelf_hi + wall
    # The switch tower fills the back of the desk beside the cabinet.
    if layout.switch_xyz[0] > 0:
        tower_x = (cab_hi, DESK_HALF_X)
    else:
        tower_x = (-DESK_HALF_X, cab_lo)
    tower_front_y = 0.115
    legs = tuple(
        box_between((x - 0.02, y - 0.02, 0.0), (x + 0.02, y + 0.02, top_lo), wood)
        for x in (-DESK_HALF_X + 0.02, DESK_HALF_X - 0.02)
        for y in (-DESK_HALF_Y + 0.02, DESK_HALF_Y - 0.02)
    )
    drawer_lo, drawer_hi = layout.drawer_x - DRAWER_WIDTH / 2, layout.drawer_x + DRAWER_WIDTH / 2
    drawer_box_z = (DRAWER_Z[0] - 0.02, DRAWER_Z[1] + 0.005)
    base = (
        # Desk top: in front of the cabinet over the full width, behind it only beside the shelf.
        box_between((-DESK_HALF_X, -DESK_HALF_Y, top_lo), (DESK_HALF_X, DOOR_Y[0], DESK_TOP_Z), wood),
        box_between((-DESK_HALF_X, DOOR_Y[0], top_lo), (shelf_lo, DESK_HALF_Y, DESK_TOP_Z), wood),
        box_between((shelf_hi, DOOR_Y[0], top_lo), (DESK_HALF_X, DESK_HALF_Y, DESK_TOP_Z), wood),
        # Drawer housing: two sides under the desk top.
        box_between((drawer_lo - 0.02, -DESK_HALF_Y, drawer_box_z[0]), (drawer_lo, DESK_HALF_Y, top_lo), wood),
        box_between((drawer_hi, -DESK_HALF_Y, drawer_box_z[0]), (drawer_hi + 0.02, DESK_HALF_Y, top_lo), wood),
        # Cabinet: side walls, back wall and top.
        box_between((cab_lo, DOOR_Y[1], DESK_TOP_Z), (shelf_lo, DESK_HALF_Y, CABINET_TOP_Z), wood),
        box_between((shelf_hi, DOOR_Y[1], DESK_TOP_Z), (cab_hi, DESK_HALF_Y, CABINET_TOP_Z), wood),
        box_between((shelf_lo, DESK_HALF_Y - wall, SHELF_TOP_Z), (shelf_hi, DESK_HALF_Y, CABINET_TOP_Z), wood),
        box_between((cab_lo, DOOR_Y[1], CABINET_TOP_Z - wall), (cab_hi, DESK_HALF_Y, CABINET_TOP_Z), wood),
        # Switch tower and the rail the switch slides on.
        box_between((tower_x[0], tower_front_y, DESK_TOP_Z), (tower_x[1], DESK_HALF_Y, CABINET_TOP_Z), wood),
        _switch_rail(layout.switch_xyz),
        # Button housing.
        box_between(
            (layout.button_xy[0] - BUTTON_FOOTPRINT / 2, layout.button_xy[1] - BUTTON_FOOTPRINT / 2, DESK_TOP_Z),
            (layout.button_xy[0] + BUTTON_FOOTPRINT / 2, layout.button_xy[1] + BUTTON_FOOTPRINT / 2, 0.467),
            BUTTON_RGBA,
        ),
    ) + legs  # big occluders first: the CPU renderer then skips shading what they hide
    door_lo, door_hi = layout.door_x
    door_mid = (door_lo + door_hi) / 2
    parts = (
        Part(
            SLIDE_DOOR,
            (
                box_between((door_lo, DOOR_Y[0], DOOR_Z[0]), (door_hi, DOOR_Y[1], DOOR_Z[1]), front),
                box_between((door_mid - 0.012, -0.03, 0.47), (door_mid + 0.012, DOOR_Y[0], 0.58), HANDLE_RGBA),
            ),
            axis=(-1.0, 0.0, 0.0),
            upper=layout.slide_upper,
            mass=DOOR_MASS,
        ),
        Part(
            DRAWER,
            _drawer_boxes(layout.drawer_x, front),
            axis=(0.0, -1.0, 0.0),
            upper=DRAWER_UPPER,
            mass=DRAWER_MASS,
        ),
        Part(
            BUTTON,
            (
                box_between(
                    (layout.button_xy[0] - 0.025, layout.button_xy[1] - 0.025, 0.467),
                    (layout.button_xy[0] + 0.025, layout.button_xy[1] + 0.025, BUTTON_TOP_Z),
                    BUTTON_RGBA,
                ),
            ),
            axis=(0.0, 0.0, -1.0),
            upper=BUTTON_UPPER,
            mass=BUTTON_MASS,
        ),
        Part(
            SWITCH,
            (Box(center=layout.switch_xyz, size=(0.03, 0.02, 0.05), rgba=SWITCH_RGBA, rpy=(-0.5236, 0.0, 0.0)),),
            axis=SWITCH_AXIS,
            upper=SWITCH_UPPER,
            mass=SWITCH_MASS,
        ),
        Part(SHELF, (box_between((shelf_lo, DOOR_Y[1], top_lo), (shelf_hi, DESK_HALF_Y, SHELF_TOP_Z), wood),)),
        Part(
            LED_LINK,
            (
                box_between(
                    (layout.led_x - 0.05, LED_Y - 0.015, LED_Z[0]),
                    (layout.led_x + 0.05, LED_Y + 0.015, LED_Z[1]),
                    LIGHT_OFF_RGBA,
                ),
            ),
        ),
        Part(
            BULB_LINK,
            (
                box_between(
                    (layout.bulb_x - 0.025, BULB_Y - 0.025, BULB_Z[0]),
                    (layout.bulb_x + 0.025, BULB_Y + 0.025, BULB_Z[1]),
                    LIGHT_OFF_RGBA,
                ),
            ),
        ),
    )
    return base, parts


def _drawer_boxes(center_x: float, rgba: RGBA) -> tuple[Box, ...]:
    """Front panel with a handle, floor, side walls and back of the drawer (closed position)."""
    lo_x, hi_x = center_x - DRAWER_WIDTH / 2, center_x + DRAWER_WIDTH / 2
    front_y, back_y = -DESK_HALF_Y, 0.15
    floor_lo = DRAWER_FLOOR_TOP_Z - 0.02
    wall_top = DRAWER_Z[1] - 0.015
    return (
        box_between((lo_x, front_y - 0.02, DRAWER_Z[0]), (hi_x, front_y, DRAWER_Z[1]), rgba),
        box_between((center_x - 0.06, front_y - 0.045, 0.34), (center_x + 0.06, front_y - 0.02, 0.36), HANDLE_RGBA),
        box_between((lo_x, front_y, floor_lo), (hi_x, back_y, DRAWER_FLOOR_TOP_Z), rgba),
        box_between((lo_x, front_y, DRAWER_FLOOR_TOP_Z), (lo_x + 0.015, back_y, wall_top), rgba),
        box_between((hi_x - 0.015, front_y, DRAWER_FLOOR_TOP_Z), (hi_x, back_y, wall_top), rgba),
        box_between((lo_x, back_y - 0.015, DRAWER_FLOOR_TOP_Z), (hi_x, back_y, wall_top), rgba),
    )


def _switch_rail(switch_xyz: Vec3) -> Box:
    """A slanted grey rail behind the switch along its travel (our design)."""
    _, ay, az = SWITCH_AXIS
    ny, nz = az, -ay  # normal pointing back and down, away from the robot
    mid = SWITCH_UPPER / 2
    x, y, z = switch_xyz
    return Box(
        center=(x, y + ay * mid + ny * 0.015, z + az * mid + nz * 0.015),
        size=(0.04, 0.01, SWITCH_UPPER + 0.07),
        rgba=SWITCH_RGBA,
        rpy=(-0.5236, 0.0, 0.0),  # tilts the box's z axis onto SWITCH_AXIS
    )


def ground_boxes(robot_base: Vec3) -> tuple[Box, ...]:
    """Floor around the desk (not rendered: it would fill most of the image, and the CPU renderer's
    cost follows the pixels it draws: BENCHMARKS.md, "The static camera's fixed geometry") and
    the pedestal the robot stands on."""
    x, y, z = robot_base
    return (
        box_between((-2.0, -2.0, -0.02), (2.0, 2.0, 0.0), FLOOR_RGBA, visible=False),
        box_between((x - 0.11, y - 0.11, 0.0), (x + 0.11, y + 0.11, z), PEDESTAL_RGBA),
    )


def block_box(scene: str, color: str) -> Box:
    if color not in BLOCK_COLORS:
        raise ValueError(f"Unknown block colour {color!r}; valid colours: {', '.join(BLOCK_COLORS)}")
    size = BLOCK_SIZES[get_layout(scene).block_sizes[color]]
    return Box(center=(0.0, 0.0, 0.0), size=size, rgba=BLOCK_RGBA[color])
