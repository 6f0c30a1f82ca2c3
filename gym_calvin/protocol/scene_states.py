"""CALVIN's physical start states from symbolic states, and symbolic states read off a physical scene.

`initial_scene_obs` places a symbolic state (`protocol.chains`) on the desk as CALVIN's evaluation
does: joints and lights, blocks in their start slots with random yaws. `symbolic_state` reads a
`SceneState` back into CALVIN's symbols (where each block is, slider and drawer, lights), which the
play agent uses to know which tasks apply.
"""

from __future__ import annotations

import numpy as np

from gym_calvin.protocol.chains import BLOCK_KEYS, SymbolicState, check_symbolic_values
from gym_calvin.protocol.task_start_states import fits_slots
from gym_calvin.sim.assets import (
    BLOCK_HEIGHT,
    DRAWER_CENTER_Y,
    DRAWER_FLOOR_TOP_Z,
    DRAWER_UPPER,
    SWITCH_UPPER,
    get_layout,
)
from gym_calvin.sim.state import BLOCK_COLORS, BUTTON, DESK, DRAWER, FLOOR, ROBOT, SHELF, SceneState

# ---- symbolic -> physical ----

# calvin_models/calvin_agent/evaluation/utils.py get_env_state_for_initial_condition (scene D):
# the slider's "left" is the door joint's upper limit, an open drawer its upper limit, a bulb that
# is on the switch at its upper limit; the start slots of the blocks and their yaw range.
BLOCK_YAW_RANGE = (np.pi / 2 - np.pi / 8, np.pi / 2 + np.pi / 8)
D_TABLE_SLOTS = ((5.00000896e-02, -1.20000177e-01, 4.59990009e-01), (2.29995412e-01, -1.19995140e-01, 4.59990010e-01))
D_CABINET_SLOTS = {
    "slider_left": (-2.40851662e-01, 9.24044687e-02, 4.60990009e-01),
    "slider_right": (7.03416330e-02, 9.24044687e-02, 4.60990009e-01),
}
# The height and yaw of the robot's neutral tool-centre point (calvin utils.py robot_obs). A grasped
# block sits at that height with the tool's yaw, so that the fingers close across its 4 cm side.
NEUTRAL_TCP_Z = 0.5712808
NEUTRAL_TCP_YAW = 1.50013585


# The key order of CALVIN's symbolic states (multistep_sequences.py get_sequences), which the
# string that seeds each start state follows.
CALVIN_STATE_KEYS = ("led", "lightbulb", "slider", "drawer", "red_block", "blue_block", "pink_block", "grasped")
_INT_KEYS = ("led", "lightbulb", "grasped")


def fnv1_32(data: bytes) -> int:
    """32-bit FNV-1 from an initial value of 0, as pyhash's fnv1_32() computes it by default."""
    value = 0
    for byte in data:
        value = (value * 0x01000193) & 0xFFFFFFFF
        value ^= byte
    return value


def calvin_state_seed(initial_state: SymbolicState) -> int:
    """The seed CALVIN's evaluation gives a symbolic start state (docs/calvin.md): pyhash's fnv1_32 of
    `str(initial_state.values())` in CALVIN's key order, the str hashed as UTF-16-LE."""
    values = [int(initial_state[k]) if k in _INT_KEYS else str(initial_state[k]) for k in CALVIN_STATE_KEYS]
    return fnv1_32(f"dict_values({values!r})".encode("utf-16-le"))


def calvin_state_rng(initial_state: SymbolicState) -> np.random.RandomState:
    """The random stream CALVIN draws a start state's table-slot order and block yaws from."""
    return np.random.RandomState(calvin_state_seed(initial_state))


def _scene_slot(scene: str, surface: str, d_slot: tuple[float, float, float]) -> np.ndarray:
    """CALVIN gives start slots for scene D only; elsewhere a slot sits at the same relative
    position inside that scene's sampling surface as the D slot inside D's surface."""
    (dx0, dx1), (dy0, dy1) = get_layout("D").surfaces[surface]
    (x0, x1), (y0, y1) = get_layout(scene).surfaces[surface]
    fx = (d_slot[0] - dx0) / (dx1 - dx0)
    fy = (d_slot[1] - dy0) / (dy1 - dy0)
    return np.array([x0 + fx * (x1 - x0), y0 + fy * (y1 - y0), d_slot[2]])


def block_slots(scene: str) -> dict[str, np.ndarray]:
    """Block start positions in `scene`: "table" (2, 3), "slider_left" (3,), "slider_right" (3,)."""
    get_layout(scene)
    return {
        "table": np.stack([_scene_slot(scene, "table", slot) for slot in D_TABLE_SLOTS]),
        **{side: _scene_slot(scene, side, slot) for side, slot in D_CABINET_SLOTS.items()},
    }


def grasped_block_pos(scene: str) -> np.ndarray:
    """Where a start state's grasped block is held (3,): over the desk top, halfway in x between the
    two table slots and in the middle of the table's sampling surface in y, at the neutral tool height.

    The neutral tool-centre point itself stands in front of the desk, above the open drawer: a block
    held there would fall into the drawer when the hand opens. Dropped from here the block lands on
    the desk, clear of the drawer, the cabinet and the blocks in the table slots (docs/calvin.md).
    """
    table_slots = block_slots(scene)["table"]
    _, (y0, y1) = get_layout(scene).surfaces["table"]
    return np.array([table_slots[:, 0].mean(), (y0 + y1) / 2, NEUTRAL_TCP_Z])


def _check_placeable(state: SymbolicState) -> None:
    check_symbolic_values(state)
    places = [state[block] for block in BLOCK_KEYS]
    if not fits_slots(state):
        raise ValueError(
            f"symbolic state {state} does not fit the block slots "
            "(two on the table, one per cabinet side, one in the drawer)"
        )
    if (
        places.count("grasped") != state["grasped"]
        or places.count("stacked_top") > 1
        or places.count("stacked_top") != places.count("stacked_bottom")
    ):
        raise ValueError(f"symbolic state {state} has an impossible grasp or stack")


TABLE_PLACES = ("table", "stacked_bottom")  # the places that take a table slot


def table_slot_index(initial_state: SymbolicState, color: str) -> int:
    """Which of the two shuffled table slots a block on the table takes, by CALVIN's rule: red the
    first; blue the second if red is on the table too, else the first; pink always the second."""
    if color == "red":
        return 0
    if color == "blue":
        return int(initial_state["red_block"] in TABLE_PLACES)
    return 1


def initial_scene_obs(
    initial_state: SymbolicState, scene: str, rng: np.random.Generator | np.random.RandomState
) -> np.ndarray:
    """CALVIN's physical start state (24,) for a symbolic state, blocks in `block_order(scene)`.

    Joints and lights as in CALVIN's evaluation; the two table slots are shuffled, then a table
    block takes one by CALVIN's rule (`table_slot_index`), a cabinet block the slot of its side;
    every block gets a yaw uniform in
    [pi/2 - pi/8, pi/2 + pi/8]. Beyond CALVIN's 192 initial states: a "drawer" block lies in the
    middle of the drawer, a "stacked_top" block on its "stacked_bottom" block (which takes a table
    slot), a "grasped" block at `grasped_block_pos(scene)` with the neutral tool's yaw. With
    `calvin_state_rng(initial_state)` the draws are CALVIN's own: the slot order, then the red, blue
    and pink yaws.
    """
    layout = get_layout(scene)
    _check_placeable(initial_state)
    slots = block_slots(scene)
    drawer_joint = DRAWER_UPPER if initial_state["drawer"] == "open" else 0.0
    table_slots = rng.permutation(slots["table"])
    yaws = {color: rng.uniform(*BLOCK_YAW_RANGE) for color in BLOCK_COLORS}
    positions: dict[str, np.ndarray] = {}
    for color in BLOCK_COLORS:
        place = initial_state[f"{color}_block"]
        if place in TABLE_PLACES:
            positions[color] = table_slots[table_slot_index(initial_state, color)]
        elif place in ("slider_left", "slider_right"):
            positions[color] = slots[place]
        elif place == "drawer":
            positions[color] = np.array(
                [
                    layout.drawer_x,
                    DRAWER_CENTER_Y - drawer_joint,
                    DRAWER_FLOOR_TOP_Z + BLOCK_HEIGHT / 2,
                ]
            )
        elif place == "grasped":
            positions[color], yaws[color] = grasped_block_pos(scene), NEUTRAL_TCP_YAW
    for color in BLOCK_COLORS:
        if initial_state[f"{color}_block"] == "stacked_top":
            bottom = next(c for c in BLOCK_COLORS if initial_state[f"{c}_block"] == "stacked_bottom")
            positions[color] = positions[bottom] + (0.0, 0.0, BLOCK_HEIGHT)

    scene_obs = np.zeros(24)
    scene_obs[0] = layout.slide_upper if initial_state["slider"] == "left" else 0.0
    scene_obs[1] = drawer_joint
    scene_obs[3] = SWITCH_UPPER if initial_state["lightbulb"] == 1 else 0.0
    scene_obs[4] = initial_state["lightbulb"]
    scene_obs[5] = initial_state["led"]
    for i, color in enumerate(layout.block_order):
        scene_obs[6 + 6 * i : 9 + 6 * i] = positions[color]
        scene_obs[11 + 6 * i] = yaws[color]
    return scene_obs


# ---- physical -> symbolic ----

SLIDER_LEFT_ABOVE = 0.14  # half the A/D slide range: past this the door counts as "left"
DRAWER_OPEN_ABOVE = DRAWER_UPPER / 2
STACK_MIN_DZ = BLOCK_HEIGHT / 2  # a block resting on another sits one block height higher


def _cabinet_side(scene: str, x: float) -> str:
    """The cabinet side whose sampling surface centre is nearer in x."""
    surfaces = get_layout(scene).surfaces
    (l0, l1), _ = surfaces["slider_left"]
    (r0, r1), _ = surfaces["slider_right"]
    return "slider_left" if abs(x - (l0 + l1) / 2) < abs(x - (r0 + r1) / 2) else "slider_right"


def block_place(state: SceneState, color: str, scene: str = "D") -> str:
    """Where a block is, as one of `BLOCK_PLACES`, or "floor" / "unknown" (CALVIN has no symbol
    for those; no task applies to such a block)."""
    block = state.blocks[color]
    if block.contacts == {ROBOT}:
        return "grasped"
    touching = [c for c in BLOCK_COLORS if c != color and f"{c}_block" in block.contacts]
    if any(state.blocks[c].pos[2] - block.pos[2] > STACK_MIN_DZ for c in touching):
        return "stacked_bottom"
    if touching and all(block.pos[2] - state.blocks[c].pos[2] > STACK_MIN_DZ for c in touching):
        return "stacked_top"
    if DRAWER in block.contacts:
        return "drawer"
    if SHELF in block.contacts:
        return _cabinet_side(scene, float(block.pos[0]))
    if DESK in block.contacts or BUTTON in block.contacts:
        return "table"
    if FLOOR in block.contacts:
        return "floor"
    return "unknown"


def symbolic_state(state: SceneState, scene: str = "D") -> SymbolicState:
    """The symbolic state (CALVIN's keys) of a physical scene; `scene` tells the cabinet sides apart."""
    get_layout(scene)
    places = {f"{color}_block": block_place(state, color, scene) for color in BLOCK_COLORS}
    return {
        "led": int(state.led),
        "lightbulb": int(state.lightbulb),
        "slider": "left" if state.slider > SLIDER_LEFT_ABOVE else "right",
        "drawer": "open" if state.drawer > DRAWER_OPEN_ABOVE else "closed",
        **places,
        "grasped": int("grasped" in places.values()),
    }
