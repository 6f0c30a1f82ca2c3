"""Symbolic start states for single-task evaluation: states reachable from CALVIN's initial states
in which a task applies and whose blocks fit the scene's physical slots."""

from __future__ import annotations

import functools

import numpy as np

from gym_calvin.protocol.chains import BLOCK_KEYS, SymbolicState, initial_states, next_state
from gym_calvin.protocol.task_specs import TASK_NAMES, check_task_name


def fits_slots(state: SymbolicState) -> bool:
    """At most two blocks on the table slots, one per cabinet side and one in the drawer."""
    places = [state[block] for block in BLOCK_KEYS]
    on_table = places.count("table") + places.count("stacked_bottom")
    return on_table <= 2 and all(places.count(p) <= 1 for p in ("slider_left", "slider_right", "drawer"))


@functools.cache
def _reachable_states(max_tasks: int) -> tuple[dict, ...]:
    """States reachable from CALVIN's initial states by at most `max_tasks` tasks, sorted."""
    seen = {tuple(state.items()) for state in initial_states()}
    frontier = [dict(items) for items in seen]
    for _ in range(max_tasks):
        successors = []
        for state in frontier:
            for task in TASK_NAMES:
                after = next_state(state, task)
                if after is not None and tuple(after.items()) not in seen:
                    seen.add(tuple(after.items()))
                    successors.append(after)
        frontier = successors
    return tuple(dict(items) for items in sorted(seen, key=lambda items: [str(v) for _, v in items]))


@functools.cache
def _task_start_states(task: str) -> tuple[dict, ...]:
    return tuple(s for s in _reachable_states(max_tasks=2) if fits_slots(s) and next_state(s, task) is not None)


def sample_task_initial_state(task: str, rng: np.random.Generator) -> SymbolicState:
    """A random symbolic state in which `task` applies, for single-task evaluation.

    Drawn uniformly from the states reachable from CALVIN's 192 initial states by at most two tasks
    (so a block can be in the drawer, in the gripper or on another block) whose blocks fit the
    physical slots of `initial_scene_obs`. For place_in_slider, place_in_drawer and stack_block one
    block is "grasped": `grasped_block` names it, `initial_scene_obs` puts it over the table
    (`scene_states.grasped_block_pos`), where letting go of it completes none of the three, and the
    env brings the hand there and closes the gripper on it before the subtask starts.
    """
    check_task_name(task)
    candidates = _task_start_states(task)
    return dict(candidates[rng.integers(len(candidates))])
