"""CALVIN's task oracles and task language, on hand-built scene snapshots."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from gym_calvin.protocol.language import EVAL_SENTENCES, TRAIN_SENTENCES, eval_sentence
from gym_calvin.protocol.task_specs import TASK_NAMES
from gym_calvin.protocol.tasks import is_task_done, relative_rotation_deg
from gym_calvin.sim.state import BLOCK_COLORS, DESK, DRAWER, ROBOT, SHELF, BlockState, SceneState

YAW = np.pi / 2


def block(x: float, contacts=(DESK,)) -> BlockState:
    """A block at rest on the desk front at `x`, turned 90 deg like CALVIN's start blocks."""
    return BlockState(pos=np.array([x, -0.1, 0.46]), euler=np.array([0.0, 0.0, YAW]), contacts=frozenset(contacts))


def scene(**changes) -> SceneState:
    """Red, blue, pink on the desk far apart, everything closed and off."""
    blocks = {"red": block(0.0), "blue": block(0.15), "pink": block(0.3)}
    blocks.update(changes.pop("blocks", {}))
    return replace(
        SceneState(slider=0.0, drawer=0.0, button=0.0, switch=0.0, lightbulb=0, led=0, blocks=blocks),
        **changes,
    )


def with_block(state: SceneState, color: str, **changes) -> SceneState:
    """`state` with some fields of one block replaced (contacts as names, vectors as lists); the
    robot's contacts follow: the blocks that touch it, and the non-block bodies it touched before."""
    new = replace(
        state.blocks[color],
        **{k: frozenset(v) if k == "contacts" else np.asarray(v, float) for k, v in changes.items()},
    )
    blocks = {**state.blocks, color: new}
    touched = {f"{c}_block" for c, b in blocks.items() if ROBOT in b.contacts}
    others = {body for body in state.robot_contacts if not body.endswith("_block")}
    return replace(state, blocks=blocks, robot_contacts=frozenset(touched | others))


def done_tasks(start: SceneState, now: SceneState) -> set[str]:
    return {task for task in TASK_NAMES if is_task_done(task, start, now)}


def test_task_names_are_calvins_34():
    assert len(TASK_NAMES) == len(set(TASK_NAMES)) == 34
    assert TASK_NAMES[0] == "rotate_red_block_right" and TASK_NAMES[-1] == "push_into_drawer"


def test_unknown_task_lists_the_valid_names():
    with pytest.raises(ValueError, match="open_drawer") as error:
        is_task_done("open_the_drawer", scene(), scene())
    assert "unknown CALVIN task 'open_the_drawer'" in str(error.value)


def test_nothing_is_done_without_change():
    assert done_tasks(scene(), scene()) == set()


def test_relative_rotation_is_world_frame_and_wraps():
    x, y, z = relative_rotation_deg(np.array([0.0, 0.0, np.radians(170)]), np.array([0.0, 0.0, np.radians(-120)]))
    assert z == pytest.approx(70) and abs(x) < 1e-9 and abs(y) < 1e-9
    # Rolling a block that is turned 90 deg about z tips it about world y, which is what counts.
    x, y, z = relative_rotation_deg(np.array([0.0, 0.0, YAW]), np.array([np.radians(20), 0.0, YAW]))
    assert (x, y, z) == pytest.approx((0, 20, 0), abs=1e-9)


@pytest.mark.parametrize("color", BLOCK_COLORS)
@pytest.mark.parametrize(("direction", "sign"), [("left", 1), ("right", -1)])
def test_rotate_fires_on_a_turn_and_not_on_near_misses(color, direction, sign):
    start = scene()
    turned = with_block(start, color, euler=[0, 0, YAW + sign * np.radians(70)], pos=start.blocks[color].pos + 0.05)
    assert done_tasks(start, turned) == {f"rotate_{color}_block_{direction}"}
    task = f"rotate_{color}_block_{direction}"
    near_misses = [
        with_block(start, color, euler=[0, 0, YAW + sign * np.radians(55)]),  # turned too little
        with_block(
            start,
            color,
            euler=[0, 0, YAW + sign * np.radians(70)],
            pos=start.blocks[color].pos + [0.11, 0, 0],
        ),
        with_block(start, color, euler=[np.radians(35), 0, YAW + sign * np.radians(70)]),  # tipped over
        with_block(start, color, euler=[0, 0, YAW + sign * np.radians(70)], contacts=[ROBOT]),  # still held
    ]
    for now in near_misses:
        assert not is_task_done(task, start, now)


@pytest.mark.parametrize("color", BLOCK_COLORS)
@pytest.mark.parametrize(("direction", "sign"), [("right", 1), ("left", -1)])
def test_push_fires_on_a_slide_and_not_on_near_misses(color, direction, sign):
    start = scene(blocks={color: block(0.1, contacts=[DESK])})
    moved = start.blocks[color].pos + [sign * 0.12, 0, 0]
    assert done_tasks(start, with_block(start, color, pos=moved, contacts=[DESK, ROBOT])) == {
        f"push_{color}_block_{direction}"
    }
    task = f"push_{color}_block_{direction}"
    assert not is_task_done(task, start, with_block(start, color, pos=start.blocks[color].pos + [sign * 0.09, 0, 0]))
    assert not is_task_done(task, start, with_block(start, color, pos=moved, contacts=[ROBOT]))  # lifted
    assert not is_task_done(task, with_block(start, color, contacts=[DESK, SHELF]), with_block(start, color, pos=moved))
    assert not is_task_done(
        f"push_{color}_block_{'left' if sign > 0 else 'right'}", start, with_block(start, color, pos=moved)
    )


@pytest.mark.parametrize(
    ("joint", "change", "task"),
    [
        ("slider", 0.16, "move_slider_left"),
        ("slider", -0.16, "move_slider_right"),
        ("drawer", 0.13, "open_drawer"),
        ("drawer", -0.13, "close_drawer"),
    ],
)
def test_joint_tasks_fire_past_their_threshold_only(joint, change, task):
    start = scene(**{joint: 0.2})
    assert done_tasks(start, replace(start, **{joint: 0.2 + change})) == {task}
    short = 0.14 if joint == "slider" else 0.11
    assert done_tasks(start, replace(start, **{joint: 0.2 + np.sign(change) * short})) == set()


@pytest.mark.parametrize("color", BLOCK_COLORS)
@pytest.mark.parametrize(
    ("surface", "part", "lift"), [("table", DESK, 0.06), ("slider", SHELF, 0.035), ("drawer", DRAWER, 0.06)]
)
def test_lift_fires_when_held_up_from_its_surface(color, surface, part, lift):
    start = with_block(scene(), color, contacts=[part])
    up = start.blocks[color].pos + [0, 0, lift]
    assert done_tasks(start, with_block(start, color, pos=up, contacts=[ROBOT])) == {f"lift_{color}_block_{surface}"}
    task = f"lift_{color}_block_{surface}"
    low = start.blocks[color].pos + [0, 0, lift - 0.02]
    assert not is_task_done(task, start, with_block(start, color, pos=low, contacts=[ROBOT]))
    assert not is_task_done(task, start, with_block(start, color, pos=up, contacts=[ROBOT, part]))
    other_surface = SHELF if part != SHELF else DESK
    assert not is_task_done(
        task,
        with_block(start, color, contacts=[other_surface]),
        with_block(start, color, pos=up, contacts=[ROBOT]),
    )


@pytest.mark.parametrize("color", BLOCK_COLORS)
@pytest.mark.parametrize(("task", "part"), [("place_in_slider", SHELF), ("place_in_drawer", DRAWER)])
def test_place_fires_when_the_held_block_is_released_on_target(color, task, part):
    start = with_block(scene(), color, contacts=[ROBOT])
    assert done_tasks(start, with_block(start, color, contacts=[part])) == {task}
    assert not is_task_done(task, start, with_block(start, color, contacts=[part, ROBOT]))  # not released
    assert not is_task_done(task, start, with_block(start, color, contacts=[DESK]))  # wrong place
    not_alone = with_block(start, color, contacts=[ROBOT, DESK])  # not held up by the robot alone
    assert not is_task_done(task, not_alone, with_block(start, color, contacts=[part]))
    other = next(c for c in BLOCK_COLORS if c != color)
    two_touched = with_block(start, other, contacts=[ROBOT, DESK])
    assert not is_task_done(task, two_touched, with_block(two_touched, color, contacts=[part]))
    # As in CALVIN, the robot touches exactly one body: a hand that also brushes the desk holds nothing.
    on_desk = replace(start, robot_contacts=start.robot_contacts | {DESK})
    assert not is_task_done(task, on_desk, with_block(on_desk, color, contacts=[part]))


@pytest.mark.parametrize("color", BLOCK_COLORS)
def test_push_into_drawer_needs_a_block_going_from_the_desk_alone_into_the_drawer(color):
    start = with_block(scene(), color, contacts=[DESK])
    assert is_task_done("push_into_drawer", start, with_block(start, color, contacts=[DRAWER]))
    assert not is_task_done(
        "push_into_drawer",
        with_block(start, color, contacts=[DESK, ROBOT]),
        with_block(start, color, contacts=[DRAWER]),
    )
    # As in CALVIN, whose end check of the robot never fails: the hand may still touch the block.
    assert is_task_done("push_into_drawer", start, with_block(start, color, contacts=[DRAWER, ROBOT]))
    other = next(c for c in BLOCK_COLORS if c != color)
    assert not is_task_done(
        "push_into_drawer",
        with_block(start, color, contacts=[DESK, f"{other}_block"]),
        with_block(start, color, contacts=[DRAWER]),
    )


def test_stack_fires_on_a_block_resting_on_blocks_only():
    start = with_block(scene(), "red", contacts=[ROBOT])
    stacked = with_block(start, "red", contacts=["blue_block"], lin_vel=[0.2, 0, -0.3])
    stacked = with_block(stacked, "blue", contacts=[DESK, "red_block"])
    assert done_tasks(start, stacked) == {"stack_block"}
    assert not is_task_done("stack_block", start, with_block(stacked, "red", lin_vel=[0, 0, -1.5]))  # still falling
    assert not is_task_done("stack_block", start, with_block(stacked, "red", ang_vel=[0, 1.2, 0]))  # still tipping
    assert not is_task_done("stack_block", start, with_block(stacked, "red", contacts=["blue_block", DESK]))
    assert not is_task_done("stack_block", with_block(start, "red", contacts=[ROBOT, "blue_block"]), stacked)


def test_unstack_fires_when_the_top_block_leaves_the_stack():
    start = with_block(scene(), "red", contacts=["blue_block"])
    start = with_block(start, "blue", contacts=[DESK, "red_block"])
    apart = with_block(with_block(start, "red", contacts=[DESK]), "blue", contacts=[DESK])
    assert done_tasks(start, apart) == {"unstack_block"}
    assert not is_task_done("unstack_block", start, with_block(apart, "red", contacts=[ROBOT, "blue_block"]))
    assert not is_task_done("unstack_block", with_block(start, "red", lin_vel=[0, 0, 1.2]), apart)  # was moving
    assert not is_task_done("unstack_block", with_block(start, "red", ang_vel=[-1.1, 0, 0]), apart)  # was turning
    # A top block the robot already holds at the start is not resting on blocks only.
    assert not is_task_done("unstack_block", with_block(start, "red", contacts=["blue_block", ROBOT]), apart)


@pytest.mark.parametrize("light", ["lightbulb", "led"])
def test_lights_fire_on_their_logical_edge(light):
    off, on = scene(**{light: 0}), scene(**{light: 1})
    assert done_tasks(off, on) == {f"turn_on_{light}"}
    assert done_tasks(on, off) == {f"turn_off_{light}"}
    assert done_tasks(on, on) == set()


def test_eval_sentences_are_calvins_one_per_task():
    assert list(EVAL_SENTENCES) == list(TASK_NAMES)
    assert eval_sentence("lift_red_block_drawer") == "Take the red block from the drawer"
    assert eval_sentence("push_into_drawer") == "slide the block that it falls into the drawer"
    assert len(set(EVAL_SENTENCES.values())) == 34
    for task, sentence in EVAL_SENTENCES.items():
        for color in BLOCK_COLORS:
            assert (color in sentence) == (f"_{color}_" in task)
    with pytest.raises(ValueError, match="valid tasks"):
        eval_sentence("fly")


def test_train_sentences_are_many_distinct_and_never_an_eval_sentence():
    assert list(TRAIN_SENTENCES) == list(TASK_NAMES)
    eval_lower = {s.lower() for s in EVAL_SENTENCES.values()}
    all_train = [s for sentences in TRAIN_SENTENCES.values() for s in sentences]
    assert len(all_train) == len(set(all_train))
    for task, sentences in TRAIN_SENTENCES.items():
        assert len(sentences) >= 16
        assert not {s.lower() for s in sentences} & eval_lower
        for color in BLOCK_COLORS:
            mentions = [color in s for s in sentences]
            assert all(mentions) if f"_{color}_" in task else not any(mentions)
