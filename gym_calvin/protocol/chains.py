"""CALVIN's symbolic task model: initial states and the 1000 evaluation chains (single-task start
states: `protocol.task_start_states`).

Their physical counterparts (CALVIN's start scene of a symbolic state, the symbols of a scene) are
`protocol.scene_states`.

A symbolic state (`SymbolicState`) is a dict with CALVIN's keys: `led`, `lightbulb` (0/1), `slider`
("left"/"right"), `drawer` ("open"/"closed"), `red_block`, `blue_block`, `pink_block` (where the
block is, one of `BLOCK_PLACES`) and `grasped` (0/1). It stays CALVIN's plain dict, typed: the chain
file stores it as JSON, and CALVIN's start-state rule seeds its generator from the dict's items.
Each task has one or more variants (a precondition and an effect); a task applies in a state when
exactly one variant's precondition holds, as in CALVIN's generator
(calvin_models/calvin_agent/evaluation/multistep_sequences.py).

`get_sequences` reproduces CALVIN's 1000 chains exactly. CALVIN draws them with numpy's legacy
RNG: for the i-th initial state it seeds with i and draws 5 distinct task indices (legacy
`choice(..., replace=False)`, which is the first 5 of a permutation) until it has that state's
share of valid chains, then shuffles all (state, chain) pairs once with seed 0. Legacy
`RandomState` streams are frozen across numpy versions, so the same draws give the same list.
`draw_sequences` draws them so; the draw takes about half a minute (most candidates fail), and every
evaluation worker would repeat it in its first reset, so `get_sequences` reads the 1000 from
`eval_chains.json`, which `scripts/write_eval_chains.py` writes from the draw (a test checks that
they are the same).
"""

from __future__ import annotations

import functools
import itertools
import json
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Literal, TypedDict

import numpy as np

from gym_calvin.protocol.task_specs import TASK_NAMES, TASK_SPECS, check_task_name
from gym_calvin.sim.state import BLOCK_COLORS

BLOCK_KEYS = tuple(f"{color}_block" for color in BLOCK_COLORS)
CHAIN_LENGTH = 5  # multistep_sequences.py seq_len
NUM_EVAL_CHAINS = 1000  # CALVIN's evaluation protocol
SUBTASK_MAX_STEPS = 360  # calvin_agent/evaluation/evaluate_policy.py EP_LEN
LONG_HORIZON = "long_horizon"  # the task name of an episode that runs a whole chain
SHUFFLE_SEED = 0  # multistep_sequences.py temp_seed(0) around the final shuffle
_PERMUTATION_BATCH = 2048  # a speed knob only: the chains do not depend on it
CHAINS_FILE = Path(__file__).with_name("eval_chains.json")  # draw_sequences(NUM_EVAL_CHAINS), stored

# The initial-state grid in CALVIN's enumeration order (multistep_sequences.py
# `possible_conditions`), kept where 1-2 blocks are on the table and at most one per cabinet side.
INITIAL_STATE_VALUES: dict[str, tuple] = {
    "led": (0, 1),
    "lightbulb": (0, 1),
    "slider": ("right", "left"),
    "drawer": ("closed", "open"),
    "red_block": ("table", "slider_right", "slider_left"),
    "blue_block": ("table", "slider_right", "slider_left"),
    "pink_block": ("table", "slider_right", "slider_left"),
    "grasped": (0,),
}
BLOCK_PLACES = ("table", "slider_right", "slider_left", "drawer", "grasped", "stacked_top", "stacked_bottom")
# Every value the keys of any symbolic state can take.
STATE_VALUES: dict[str, tuple] = {
    **INITIAL_STATE_VALUES,
    **{block: BLOCK_PLACES for block in BLOCK_KEYS},
    "grasped": (0, 1),
}

BlockPlace = Literal["table", "slider_right", "slider_left", "drawer", "grasped", "stacked_top", "stacked_bottom"]


class SymbolicState(TypedDict):
    """CALVIN's symbolic state: the lights, the door and drawer, where each block is, and whether the
    robot holds a block (the keys and values of CALVIN's task model)."""

    led: Literal[0, 1]
    lightbulb: Literal[0, 1]
    slider: Literal["left", "right"]
    drawer: Literal["open", "closed"]
    red_block: BlockPlace
    blue_block: BlockPlace
    pink_block: BlockPlace
    grasped: Literal[0, 1]


TASK_CATEGORIES: dict[str, int] = {name: spec.category for name, spec in TASK_SPECS.items()}


@dataclass(frozen=True)
class Variant:
    """One way a task can apply: every key of `condition` takes one of its allowed values."""

    condition: dict[str, tuple]
    effect: dict[str, object]

    def holds(self, state: SymbolicState) -> bool:
        return all(state[key] in allowed for key, allowed in self.condition.items())


# CALVIN's preconditions and effects (multistep_sequences.py `tasks`), one function per task family
# (`protocol.task_specs`) returning the task's variants.
_FREE = {"grasped": (0,)}
_HOLDING = {"grasped": (1,)}
_BLOCK_PAIRS = tuple(itertools.permutations(BLOCK_KEYS, 2))


def _on_table_variants(color: str, direction: str) -> tuple[Variant, ...]:
    block = f"{color}_block"
    return (Variant({block: ("table",), **_FREE}, {block: "table"}),)


def _slider_variants(direction: str) -> tuple[Variant, ...]:
    start = "right" if direction == "left" else "left"
    return (Variant({"slider": (start,), **_FREE}, {"slider": direction}),)


def _drawer_variants(direction: str) -> tuple[Variant, ...]:
    start, end = ("closed", "open") if direction == "open" else ("open", "closed")
    return (Variant({"drawer": (start,), **_FREE}, {"drawer": end}),)


def _lift_variants(color: str, surface: str) -> tuple[Variant, ...]:
    block = f"{color}_block"
    lifted = {block: "grasped", "grasped": 1}
    if surface == "table":
        return (Variant({block: ("table",), **_FREE}, lifted),)
    if surface == "slider":  # a block in the cabinet can be lifted from the side the door leaves open
        return (
            Variant({block: ("slider_left",), "slider": ("right",), **_FREE}, lifted),
            Variant({block: ("slider_right",), "slider": ("left",), **_FREE}, lifted),
        )
    return (Variant({block: ("drawer",), "drawer": ("open",), **_FREE}, lifted),)


def _place_variants(surface: str) -> tuple[Variant, ...]:
    if surface == "slider":  # CALVIN puts the block on the side named like the door's position
        return tuple(
            Variant({block: ("grasped",), "slider": (side,), **_HOLDING}, {block: f"slider_{side}", "grasped": 0})
            for block in BLOCK_KEYS
            for side in ("right", "left")
        )
    return tuple(
        Variant({block: ("grasped",), "drawer": ("open",), **_HOLDING}, {block: "drawer", "grasped": 0})
        for block in BLOCK_KEYS
    )


def _stack_variants() -> tuple[Variant, ...]:
    return tuple(
        Variant(
            {top: ("grasped",), bottom: ("table",), **_HOLDING},
            {top: "stacked_top", bottom: "stacked_bottom", "grasped": 0},
        )
        for top, bottom in _BLOCK_PAIRS
    )


def _unstack_variants() -> tuple[Variant, ...]:
    return tuple(
        Variant({top: ("stacked_top",), bottom: ("stacked_bottom",), **_FREE}, {top: "table", bottom: "table"})
        for top, bottom in _BLOCK_PAIRS
    )


def _light_variants(light: str, on: bool) -> tuple[Variant, ...]:
    return (Variant({light: (int(not on),), **_FREE}, {light: int(on)}),)


def _push_into_drawer_variants() -> tuple[Variant, ...]:
    # Only the one block on the table, with the other two in the cabinet, can be pushed in.
    in_cabinet = ("slider_right", "slider_left")
    return tuple(
        Variant(
            {
                block: ("table",),
                **{other: in_cabinet for other in BLOCK_KEYS if other != block},
                "drawer": ("open",),
                **_FREE,
            },
            {block: "drawer"},
        )
        for block in BLOCK_KEYS
    )


FAMILY_VARIANTS = {
    "rotate_block": _on_table_variants,
    "push_block": _on_table_variants,
    "move_slider": _slider_variants,
    "move_drawer": _drawer_variants,
    "lift_block": _lift_variants,
    "place_block": _place_variants,
    "stack_block": _stack_variants,
    "unstack_block": _unstack_variants,
    "toggle_light": _light_variants,
    "push_into_drawer": _push_into_drawer_variants,
}
TASK_VARIANTS: dict[str, tuple[Variant, ...]] = {
    name: FAMILY_VARIANTS[spec.family](**spec.args) for name, spec in TASK_SPECS.items()
}


def _apply(state: SymbolicState, task: str) -> SymbolicState | None:
    matching = [variant for variant in TASK_VARIANTS[task] if variant.holds(state)]
    if len(matching) != 1:
        return None
    return {**state, **matching[0].effect}


def _is_valid(state: SymbolicState, chain: tuple[str, ...]) -> bool:
    if len({TASK_CATEGORIES[task] for task in chain}) != len(chain):
        return False
    for task in chain:
        state = _apply(state, task)
        if state is None:
            return False
    return True


def next_state(state: SymbolicState, task: str) -> SymbolicState | None:
    """The symbolic state after `task`, or None where it does not apply (no variant, or more than
    one, holds)."""
    check_task_name(task)
    check_symbolic_values(state)
    return _apply(state, task)


def is_valid_chain(state: SymbolicState, chain: tuple[str, ...]) -> bool:
    """Every task applies in turn and no two tasks share a category."""
    for task in chain:
        check_task_name(task)
    check_symbolic_values(state)
    return _is_valid(state, chain)


def initial_states() -> list[dict]:
    """CALVIN's 192 evaluation initial states, in CALVIN's order."""
    states = []
    for values in itertools.product(*INITIAL_STATE_VALUES.values()):
        state = dict(zip(INITIAL_STATE_VALUES, values, strict=True))
        places = [state[block] for block in BLOCK_KEYS]
        if places.count("table") in (1, 2) and places.count("slider_right") < 2 and places.count("slider_left") < 2:
            states.append(state)
    return states


def _valid_openings(state: SymbolicState) -> np.ndarray:
    """(34, 34) bool: whether a chain may start with task a then task b."""
    n = len(TASK_NAMES)
    valid = np.zeros((n, n), dtype=bool)
    for a, first in enumerate(TASK_NAMES):
        after = _apply(state, first)
        if after is None:
            continue
        for b, second in enumerate(TASK_NAMES):
            valid[a, b] = TASK_CATEGORIES[first] != TASK_CATEGORIES[second] and _apply(after, second) is not None
    return valid


def _chains_for_state(state: SymbolicState, count: int, seed: int) -> list[tuple[str, ...]]:
    """CALVIN's draws for one initial state: a legacy-seeded stream of permutations of the task
    indices; the first 5 of each is a candidate chain, kept if valid, until `count` are kept."""
    rng = np.random.RandomState(seed)
    task_ids = np.arange(len(TASK_NAMES))
    valid_openings = _valid_openings(state)
    # Permutations are made a batch at a time, each by an in-place legacy shuffle of a fresh arange
    # (the same draws as `permutation`); most fail on their first two tasks, tested in one numpy step.
    batch = np.tile(task_ids, (_PERMUTATION_BATCH, 1))
    rows = list(batch)
    chains = []
    while len(chains) < count:
        batch[:] = task_ids
        for row in rows:
            rng.shuffle(row)
        for k in np.flatnonzero(valid_openings[batch[:, 0], batch[:, 1]]):
            chain = tuple(TASK_NAMES[i] for i in batch[k, :CHAIN_LENGTH])
            if _is_valid(state, chain):
                chains.append(chain)
                if len(chains) == count:
                    break
    return chains


Chains = tuple[tuple[tuple[tuple[str, object], ...], tuple[str, ...]], ...]  # ((state items), tasks) pairs


@functools.lru_cache(maxsize=4)
def draw_sequences(num_sequences: int) -> Chains:
    """CALVIN's first `num_sequences` chains, drawn as CALVIN draws them."""
    states = initial_states()
    # As np.array_split splits: the first (n % 192) states get one chain more than the others.
    base, extra = divmod(num_sequences, len(states))
    pairs = [
        (tuple(state.items()), chain)
        for index, state in enumerate(states)
        for chain in _chains_for_state(state, base + (index < extra), seed=index)
    ]
    np.random.RandomState(SHUFFLE_SEED).shuffle(pairs)
    return tuple(pairs)


def chains_json(chains: Chains) -> str:
    """One chain per line: {"initial_state": {...}, "tasks": [...]}, the state's keys in CALVIN's order."""
    rows = [
        json.dumps({"initial_state": dict(state), "tasks": list(tasks)}, separators=(",", ":"))
        for state, tasks in chains
    ]
    return "[\n" + ",\n".join(rows) + "\n]\n"


@functools.cache
def _stored_sequences() -> Chains:
    rows = json.loads(CHAINS_FILE.read_text())
    return tuple((tuple(row["initial_state"].items()), tuple(row["tasks"])) for row in rows)


def get_sequences(num_sequences: int = NUM_EVAL_CHAINS) -> list[tuple[SymbolicState, tuple[str, ...]]]:
    """CALVIN's evaluation chains, (symbolic initial state, 5 task names), exactly CALVIN's list."""
    if not isinstance(num_sequences, int) or num_sequences < 1:
        raise ValueError(f"num_sequences must be a positive int, got {num_sequences!r}")
    chains = _stored_sequences() if num_sequences == NUM_EVAL_CHAINS else draw_sequences(num_sequences)
    return [(dict(state), chain) for state, chain in chains]


def chain_index(seed: int) -> int:
    """The evaluation chain a long-horizon episode seeded with `seed` runs: `seed % 1000`.

    lerobot-eval seeds episode i with `--seed` (default 1000) + i, so its first N episodes run
    CALVIN's first N chains."""
    return int(seed) % NUM_EVAL_CHAINS


def max_episode_steps(task: str) -> int:
    """A chain gets 360 steps for each of its 5 subtasks, a single task 360."""
    return CHAIN_LENGTH * SUBTASK_MAX_STEPS if task == LONG_HORIZON else SUBTASK_MAX_STEPS


def grasped_block(state: SymbolicState) -> str | None:
    """The colour of the block the symbolic state has in the gripper, if any."""
    held = [block.removesuffix("_block") for block in BLOCK_KEYS if state[block] == "grasped"]
    return held[0] if held else None


def check_symbolic_values(state: SymbolicState) -> None:
    for key, allowed in STATE_VALUES.items():
        if key not in state:
            raise ValueError(f"symbolic state lacks {key!r}; it needs the keys {list(STATE_VALUES)}")
        if state[key] not in allowed:
            raise ValueError(f"symbolic state has {key}={state[key]!r}; allowed values: {allowed}")


def write_chains_file(path: Path = CHAINS_FILE) -> None:
    """Write the draw of CALVIN's 1000 chains to `path` (whole or not at all)."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
    with os.fdopen(fd, "w") as f:
        f.write(chains_json(draw_sequences(NUM_EVAL_CHAINS)))
    os.chmod(tmp, 0o644)
    os.replace(tmp, path)
