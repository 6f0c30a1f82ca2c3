"""CALVIN's evaluation chains, symbolic states and physical start states."""

from __future__ import annotations

import hashlib
import json
import typing
from dataclasses import replace

import numpy as np
import pytest

from gym_calvin.protocol.chains import (
    CHAINS_FILE,
    NUM_EVAL_CHAINS,
    STATE_VALUES,
    TASK_CATEGORIES,
    SymbolicState,
    chains_json,
    draw_sequences,
    get_sequences,
    grasped_block,
    initial_states,
    is_valid_chain,
    next_state,
)
from gym_calvin.protocol.scene_states import (
    BLOCK_YAW_RANGE,
    CALVIN_STATE_KEYS,
    block_slots,
    calvin_state_rng,
    calvin_state_seed,
    fnv1_32,
    grasped_block_pos,
    initial_scene_obs,
    symbolic_state,
)
from gym_calvin.protocol.task_specs import TASK_NAMES
from gym_calvin.protocol.task_start_states import sample_task_initial_state
from gym_calvin.sim.assets import (
    BLOCK_SIZES,
    DESK_HALF_X,
    DESK_HALF_Y,
    DOOR_Y,
    DRAWER_UPPER,
    SCENES,
    SWITCH_UPPER,
    block_order,
    get_layout,
)
from gym_calvin.sim.state import BLOCK_COLORS, DESK, DRAWER, ROBOT, SHELF, BlockState, SceneState

# sha256 of CALVIN's 1000 chains (shared/calvin/eval_sequences.json, made by CALVIN's own generator)
# serialised as json.dumps([{"initial_state": s, "tasks": [...]}, ...], sort_keys=True, separators=(",", ":")).
CALVIN_CHAINS_SHA256 = "e0b61a936bb69f886e171c920508f36961ad1885531331f6a46964d0aba49e52"


def test_generator_reproduces_calvins_1000_chains_and_the_stored_file_is_its_draw():
    drawn = draw_sequences(NUM_EVAL_CHAINS)
    text = json.dumps(
        [{"initial_state": dict(s), "tasks": list(t)} for s, t in drawn], sort_keys=True, separators=(",", ":")
    )
    assert hashlib.sha256(text.encode()).hexdigest() == CALVIN_CHAINS_SHA256
    assert CHAINS_FILE.read_text() == chains_json(drawn)
    chains = get_sequences()
    assert [(tuple(state.items()), tasks) for state, tasks in chains] == list(drawn)
    # Every chain is valid from its start state, and callers get copies they may change.
    assert all(is_valid_chain(state, tasks) for state, tasks in chains)
    chains[0][0]["led"] = "changed"
    assert get_sequences()[0][0]["led"] in (0, 1)


def test_a_short_list_is_made_the_same_way():
    chains = get_sequences(192 + 3)
    per_state = {}
    for state, _ in chains:
        key = tuple(state.items())
        per_state[key] = per_state.get(key, 0) + 1
    assert len(per_state) == 192 and sorted(per_state.values()) == [1] * 189 + [2] * 3
    assert len(get_sequences(10)) == 10  # fewer chains than states: some states get none
    with pytest.raises(ValueError, match="positive int"):
        get_sequences(0)


def test_initial_states_are_calvins_192():
    states = initial_states()
    assert len(states) == 192 == len({tuple(s.items()) for s in states})
    for state in states:
        places = [state[f"{c}_block"] for c in BLOCK_COLORS]
        assert places.count("table") in (1, 2) and state["grasped"] == 0
        assert places.count("slider_left") <= 1 and places.count("slider_right") <= 1


def test_state_machine_applies_a_task_only_when_unambiguous():
    state = dict(initial_states()[0])  # led 0, bulb 0, slider right, drawer closed
    state.update(red_block="table", blue_block="table", pink_block="slider_left")
    after_lift = next_state(state, "lift_red_block_table")
    assert after_lift["red_block"] == "grasped" and after_lift["grasped"] == 1
    assert next_state(after_lift, "rotate_blue_block_left") is None  # hands are full
    stacked = next_state(after_lift, "stack_block")
    assert (stacked["red_block"], stacked["blue_block"], stacked["grasped"]) == (
        "stacked_top",
        "stacked_bottom",
        0,
    )
    assert next_state(stacked, "unstack_block")["red_block"] == "table"
    # Two blocks to stack onto: CALVIN rejects the ambiguous task.
    three_on_table = {**after_lift, "pink_block": "table"}
    assert next_state(three_on_table, "stack_block") is None
    assert next_state(state, "lift_pink_block_slider") is not None  # slider right leaves the left side open
    assert next_state({**state, "slider": "left"}, "lift_pink_block_slider") is None
    assert not is_valid_chain(
        state, ("open_drawer", "close_drawer", "turn_on_led", "turn_on_lightbulb", "lift_red_block_table")
    )
    with pytest.raises(ValueError, match="valid tasks"):
        next_state(state, "dance")
    with pytest.raises(ValueError, match="slider='middle'"):
        next_state({**state, "slider": "middle"}, "move_slider_left")


def test_task_categories_cover_all_tasks():
    assert set(TASK_CATEGORIES) == set(TASK_NAMES)
    assert TASK_CATEGORIES["turn_on_led"] == TASK_CATEGORIES["turn_off_lightbulb"]
    assert TASK_CATEGORIES["lift_red_block_table"] != TASK_CATEGORIES["lift_red_block_slider"]


@pytest.mark.parametrize("task", TASK_NAMES)
def test_sampled_task_start_states_admit_the_task_and_fit_the_scene(task):
    rng = np.random.default_rng(0)
    for _ in range(5):
        state = sample_task_initial_state(task, rng)
        assert next_state(state, task) is not None
        needs_grasp = task in ("place_in_slider", "place_in_drawer", "stack_block")
        assert (grasped_block(state) is not None) == needs_grasp
        for scene in SCENES:
            assert initial_scene_obs(state, scene, rng).shape == (24,)


def _scene_state(scene_obs: np.ndarray, scene: str, initial_state: dict) -> SceneState:
    """A physical snapshot for a start state, with the contacts a block in its slot would have."""
    contact_of = {
        "table": DESK,
        "slider_left": SHELF,
        "slider_right": SHELF,
        "drawer": DRAWER,
        "grasped": ROBOT,
    }
    blocks = {}
    for i, color in enumerate(block_order(scene)):
        pose = scene_obs[6 + 6 * i : 12 + 6 * i]
        contacts = {contact_of[initial_state[f"{color}_block"]]}
        blocks[color] = BlockState(pos=pose[:3], euler=pose[3:], contacts=frozenset(contacts))
    return SceneState(
        slider=scene_obs[0],
        drawer=scene_obs[1],
        button=scene_obs[2],
        switch=scene_obs[3],
        lightbulb=int(scene_obs[4]),
        led=int(scene_obs[5]),
        blocks=blocks,
    )


def test_every_chain_starts_where_calvins_rule_puts_its_blocks():
    """CALVIN's rule, written from its description: shuffle the two table slots, then red on the
    table takes the first, blue the second if red is on the table and else the first, pink on the
    table always the second; cabinet blocks take their side's slot; then the red, blue, pink yaws."""
    slots = block_slots("D")
    pink_alone_on_table = 0
    for index, (state, _) in enumerate(get_sequences()):
        rng = calvin_state_rng(state)
        table = rng.permutation(slots["table"])
        yaws = [rng.uniform(*BLOCK_YAW_RANGE) for _ in BLOCK_COLORS]
        red_on_table = state["red_block"] == "table"
        expected_table = {"red": table[0], "blue": table[1] if red_on_table else table[0], "pink": table[1]}
        obs = initial_scene_obs(state, "D", calvin_state_rng(state))
        for i, color in enumerate(BLOCK_COLORS):  # scene D lists the blocks as red, blue, pink
            place = state[f"{color}_block"]
            want = expected_table[color] if place == "table" else slots[place]
            np.testing.assert_array_equal(obs[6 + 6 * i : 9 + 6 * i], want, err_msg=f"chain {index}, {color}")
            assert obs[11 + 6 * i] == yaws[i], f"chain {index}, {color} yaw"
        places = [state[f"{c}_block"] for c in BLOCK_COLORS]
        pink_alone_on_table += places[2] == "table" and places.count("table") == 1
    # Where pink is the only block on the table, it takes the second slot, not the first.
    assert pink_alone_on_table == 166


def test_start_states_are_seeded_as_calvin_seeds_them():
    assert fnv1_32(b"hello world") == 2805756500  # pyhash's documented fnv1_32 value
    state, _ = get_sequences()[0]
    as_calvin_builds_it = {key: state[key] for key in CALVIN_STATE_KEYS}
    expected = fnv1_32(str(as_calvin_builds_it.values()).encode("utf-16-le"))
    assert calvin_state_seed(dict(sorted(state.items()))) == expected  # whatever our dict's key order
    first = initial_scene_obs(state, "D", calvin_state_rng(state))
    np.testing.assert_array_equal(initial_scene_obs(state, "D", calvin_state_rng(state)), first)


@pytest.mark.parametrize("scene", SCENES)
def test_initial_scene_obs_puts_blocks_in_their_slots_in_scene_order(scene):
    slots = block_slots(scene)
    rng = np.random.default_rng(1)
    table_orders = set()
    for state in initial_states():
        obs = initial_scene_obs(state, scene, rng)
        assert obs[0] == (get_layout(scene).slide_upper if state["slider"] == "left" else 0.0)
        assert obs[1] == (DRAWER_UPPER if state["drawer"] == "open" else 0.0)
        assert obs[2] == 0.0 and obs[3] == (SWITCH_UPPER if state["lightbulb"] else 0.0)
        assert (obs[4], obs[5]) == (state["lightbulb"], state["led"])
        table_positions = []
        for i, color in enumerate(block_order(scene)):
            pos, euler = obs[6 + 6 * i : 9 + 6 * i], obs[9 + 6 * i : 12 + 6 * i]
            place = state[f"{color}_block"]
            assert BLOCK_YAW_RANGE[0] <= euler[2] <= BLOCK_YAW_RANGE[1] and not euler[:2].any()
            if place == "table":
                assert any(np.allclose(pos, slot) for slot in slots["table"])
                table_positions.append(pos)
            else:
                assert np.allclose(pos, slots[place])
        if len(table_positions) == 2:
            assert not np.allclose(*table_positions)
            table_orders.add(tuple(table_positions[0]))
        assert symbolic_state(_scene_state(obs, scene, state), scene) == state
    assert len(table_orders) == 2  # the two table slots are shuffled


def test_scene_d_slots_are_calvins_and_block_orders_differ_per_scene():
    slots = block_slots("D")
    # calvin_agent's evaluation utils, to the digits it gives them.
    table = [(0.0500000896, -0.120000177, 0.459990009), (0.229995412, -0.11999514, 0.45999001)]
    assert np.allclose(slots["table"], table)
    assert np.allclose(slots["slider_left"], (-0.240851662, 0.0924044687, 0.460990009))
    assert np.allclose(slots["slider_right"], (0.070341633, 0.0924044687, 0.460990009))
    assert block_order("A") == ("pink", "blue", "red") and block_order("C") == ("blue", "red", "pink")
    assert block_order("B") == block_order("D") == ("red", "blue", "pink")
    # In B and C the cabinet sides lie further right, and each slot stays on its own side.
    assert slots["slider_left"][0] < block_slots("B")["slider_left"][0] < block_slots("B")["slider_right"][0]
    with pytest.raises(ValueError, match="valid scenes"):
        block_order("E")


def test_initial_scene_obs_places_stacks_drawer_and_grasped_blocks():
    rng = np.random.default_rng(2)
    base = dict(initial_states()[0])
    stacked = {
        **base,
        "red_block": "stacked_top",
        "blue_block": "stacked_bottom",
        "pink_block": "slider_left",
    }
    obs = initial_scene_obs(stacked, "D", rng)
    assert np.allclose(obs[6:9], obs[12:15] + (0, 0, 0.04))
    in_drawer = {
        **base,
        "drawer": "open",
        "red_block": "drawer",
        "blue_block": "table",
        "pink_block": "slider_left",
    }
    obs = initial_scene_obs(in_drawer, "D", rng)
    assert obs[1] == DRAWER_UPPER and obs[8] < 0.40 and obs[7] < -0.181  # out in front of the desk
    held = {**base, "grasped": 1, "pink_block": "grasped", "red_block": "table", "blue_block": "slider_right"}
    assert grasped_block(held) == "pink"
    assert initial_scene_obs(held, "A", rng)[8] > 0.5  # pink is first in A, up at the tool


@pytest.mark.parametrize("scene", SCENES)
def test_a_grasped_block_starts_over_the_desk_clear_of_the_drawer_cabinet_button_and_table_blocks(scene):
    """Let go of where it starts, the block must complete neither place task nor stack_block."""
    held = grasped_block_pos(scene)
    reach = max(BLOCK_SIZES["big"]) / 2  # how far a block reaches from its centre along its long side
    # Over the desk top (the open drawer sticks out in front of it) and in front of the cabinet.
    assert abs(held[0]) < DESK_HALF_X - reach and -DESK_HALF_Y + reach < held[1] < DOOR_Y[0] - reach
    layout = get_layout(scene)
    for xy in (*block_slots(scene)["table"][:, :2], layout.button_xy):
        assert np.linalg.norm(held[:2] - xy) > 2 * reach
    state = {**initial_states()[0], "grasped": 1, "red_block": "table", "blue_block": "table", "pink_block": "grasped"}
    obs = initial_scene_obs(state, scene, np.random.default_rng(0))
    pink = block_order(scene).index("pink")
    np.testing.assert_array_equal(obs[6 + 6 * pink : 9 + 6 * pink], held)


def test_initial_scene_obs_rejects_bad_states():
    rng = np.random.default_rng(0)
    state = dict(initial_states()[0])
    with pytest.raises(ValueError, match="lacks 'led'"):
        initial_scene_obs({k: v for k, v in state.items() if k != "led"}, "D", rng)
    with pytest.raises(ValueError, match="red_block='shelf'"):
        initial_scene_obs({**state, "red_block": "shelf"}, "D", rng)
    with pytest.raises(ValueError, match="block slots"):
        initial_scene_obs({**state, "red_block": "table", "blue_block": "table", "pink_block": "table"}, "D", rng)
    with pytest.raises(ValueError, match="impossible grasp"):
        initial_scene_obs({**state, "red_block": "grasped", "grasped": 0}, "D", rng)
    with pytest.raises(ValueError, match="valid scenes"):
        initial_scene_obs(state, "Z", rng)


def test_symbolic_state_reads_grasp_and_stack_from_contacts():
    rng = np.random.default_rng(3)
    state = {**initial_states()[0], "red_block": "table", "blue_block": "table", "pink_block": "slider_right"}
    physical = _scene_state(initial_scene_obs(state, "D", rng), "D", state)
    red, blue = physical.blocks["red"], physical.blocks["blue"]
    on_top = BlockState(pos=blue.pos + (0, 0, 0.04), euler=red.euler, contacts=frozenset({"blue_block"}))
    under = BlockState(pos=blue.pos, euler=blue.euler, contacts=frozenset({DESK, "red_block"}))
    stacked = symbolic_state(replace(physical, blocks={**physical.blocks, "red": on_top, "blue": under}))
    assert (stacked["red_block"], stacked["blue_block"], stacked["grasped"]) == (
        "stacked_top",
        "stacked_bottom",
        0,
    )
    held = BlockState(pos=red.pos + (0, 0, 0.1), euler=red.euler, contacts=frozenset({ROBOT}))
    lifted = symbolic_state(replace(physical, blocks={**physical.blocks, "red": held}))
    assert (lifted["red_block"], lifted["grasped"]) == ("grasped", 1)


def test_the_typed_symbolic_state_names_every_key_and_value_of_the_task_model():
    hints = typing.get_type_hints(SymbolicState)
    assert list(hints) == list(STATE_VALUES)
    for key, allowed in STATE_VALUES.items():
        assert set(typing.get_args(hints[key])) == set(allowed), key
    assert all(set(state) == set(hints) for state, _ in get_sequences(20))
