"""gym_calvin's 34 oracles against CALVIN's own Tasks on random pairs of scene snapshots
(`scripts/calvin_parity.py --oracle-pairs N`, in a Python where calvin_env is importable).

A snapshot is a random gym_calvin `SceneState` (poses, velocities, contacts, joints, lights), or one
changed at random from another; `calvin_info` translates it into the start_info / end_info dicts
CALVIN's Tasks judge, with calvin_env's body and link ids.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation
from tqdm import tqdm

from gym_calvin.protocol.task_specs import TASK_NAMES
from gym_calvin.protocol.tasks import is_task_done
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

# Body and link ids the translated snapshots use (calvin_env's body order; the table's links are its URDF's order).
SNAPSHOT_UIDS = {ROBOT: 0, "red_block": 2, "blue_block": 3, "pink_block": 4, "table": 5, FLOOR: 6}
TABLE_LINKS = {DESK: ("base_link", -1), BUTTON: ("button_link", 0), SWITCH: ("switch_link", 1)}
TABLE_LINKS |= {SLIDE_DOOR: ("slide_link", 2), DRAWER: ("drawer_link", 3), SHELF: ("plank_link", 6)}


def _contact(part: str) -> tuple:
    """A PyBullet contact point as CALVIN's Tasks read it: (.., .., body B, .., link B)."""
    if part in TABLE_LINKS:
        return (0, -1, SNAPSHOT_UIDS["table"], -1, TABLE_LINKS[part][1])
    return (0, -1, SNAPSHOT_UIDS[part], -1, 7 if part == ROBOT else -1)


def calvin_info(state) -> dict:
    """A gym_calvin SceneState as the start_info / end_info dicts CALVIN's Tasks judge."""
    blocks = {
        f"block_{color}": {
            "uid": SNAPSHOT_UIDS[f"{color}_block"],
            "current_pos": tuple(block.pos),
            "current_orn": tuple(Rotation.from_euler("xyz", block.euler).as_quat()),
            "current_lin_vel": tuple(block.lin_vel),
            "current_ang_vel": tuple(block.ang_vel),
            "contacts": [_contact(part) for part in sorted(block.contacts)],
        }
        for color, block in state.blocks.items()
    }
    robot_parts = sorted(DESK if part == DESK else part for part in state.robot_contacts)
    return {
        "robot_info": {"uid": SNAPSHOT_UIDS[ROBOT], "contacts": [_contact(part) for part in robot_parts]},
        "scene_info": {
            "movable_objects": blocks,
            "fixed_objects": {"table": {"uid": SNAPSHOT_UIDS["table"], "links": dict(TABLE_LINKS.values())}},
            "doors": {"base__slide": {"current_state": state.slider}, "base__drawer": {"current_state": state.drawer}},
            "lights": {"lightbulb": {"logical_state": state.lightbulb}, "led": {"logical_state": state.led}},
        },
    }


def random_snapshot(rng: np.random.Generator, like=None):
    """A random SceneState, or one changed at random from `like`: poses, velocities (sometimes above
    CALVIN's 1 m/s and 1 rad/s), symmetric contacts, the robot's contacts, joints and lights."""
    surfaces = [DESK, SHELF, DRAWER, SLIDE_DOOR, BUTTON, SWITCH, FLOOR]
    parts = {color: set(rng.choice(surfaces, size=int(rng.integers(0, 3)), replace=False)) for color in BLOCK_COLORS}
    held = [color for color in BLOCK_COLORS if rng.random() < 0.35]
    for color in held:
        parts[color] = {ROBOT} if rng.random() < 0.5 else parts[color] | {ROBOT}
    for a, b in ((0, 1), (0, 2), (1, 2)):
        if rng.random() < 0.25:
            parts[BLOCK_COLORS[a]].add(f"{BLOCK_COLORS[b]}_block")
            parts[BLOCK_COLORS[b]].add(f"{BLOCK_COLORS[a]}_block")
    blocks = {}
    for color in BLOCK_COLORS:
        base = like.blocks[color] if like is not None else None
        pos = rng.uniform([-0.3, -0.15, 0.44], [0.3, 0.15, 0.6]) if base is None else base.pos + rng.normal(0, 0.08, 3)
        yaw_turn = rng.uniform(-np.pi, np.pi)
        euler = (
            np.array([rng.normal(0, 0.3), rng.normal(0, 0.3), yaw_turn])
            if base is None
            else base.euler + rng.normal(0, [0.2, 0.2, 1.5])
        )
        speeds = lambda: rng.normal(0, 0.6, 3)  # noqa: E731
        blocks[color] = BlockState(
            pos=pos, euler=euler, lin_vel=speeds(), ang_vel=speeds(), contacts=frozenset(parts[color])
        )
    robot = {f"{color}_block" for color in BLOCK_COLORS if ROBOT in parts[color]}
    robot |= {part for part in (DESK, FLOOR) if rng.random() < 0.15}
    joints = (
        rng.uniform(0, [0.28, 0.22, 0.02, 0.088])
        if like is None
        else np.array([like.slider, like.drawer, like.button, like.switch]) + rng.normal(0, 0.1, 4)
    )
    lights = rng.integers(0, 2, 2)
    return SceneState(*joints, int(lights[0]), int(lights[1]), blocks, frozenset(robot))


def oracle_pairs(count: int, seed: int) -> dict:
    """How often gym_calvin's 34 oracles and CALVIN's own Tasks (calvin_env, conf/tasks/
    new_playtable_tasks.yaml) disagree on `count` random (start, end) snapshot pairs, per task."""
    import yaml
    from calvin_env.envs.tasks import Tasks

    tasks_file = Path(importlib.util.find_spec("calvin_env").origin).parents[1] / "conf/tasks/new_playtable_tasks.yaml"
    calvin_tasks = Tasks(yaml.safe_load(tasks_file.read_text())["tasks"])
    rng = np.random.default_rng(seed)
    differ = dict.fromkeys(TASK_NAMES, 0)
    done = dict.fromkeys(TASK_NAMES, 0)
    for _ in tqdm(range(count), desc="snapshot pairs", unit="pair"):
        start = random_snapshot(rng)
        end = random_snapshot(rng, like=start)
        theirs = calvin_tasks.get_task_info(calvin_info(start), calvin_info(end))
        for task in TASK_NAMES:
            ours = is_task_done(task, start, end)
            differ[task] += int(ours != (task in theirs))
            done[task] += int(task in theirs)
    figures = {"oracle_pairs": count, "oracle_differing_pairs": sum(differ.values())}
    figures |= {f"oracle_{task}_differ": n for task, n in differ.items() if n}
    figures["oracle_pairs_where_calvin_fires"] = sum(done.values())
    return figures
