"""One plan per task family of CALVIN's 34 tasks, on the play agent's motion primitives.

Each plan is a few tool-pose waypoints (approach, contact, manipulate, retreat) read off the true
state; every waypoint, speed, pause and grasp choice is drawn at random, so that one task yields many
different trajectories, as human play does. `FAMILY_PLANS` maps each family of
`gym_calvin.protocol.task_specs` to its plan (`block_plans`, `fixture_plans`), called with the agent and
the task's arguments.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator

import numpy as np

from gym_calvin.play.block_plans import (
    lift_block,
    place_block,
    push_block,
    push_into_drawer,
    rotate_block,
    stack_block,
    unstack_block,
)
from gym_calvin.play.fixture_plans import move_drawer, move_slider, toggle_light

# One plan per task family (`protocol.task_specs`), called with the agent and the task's arguments.
FAMILY_PLANS: dict[str, Callable[..., Iterator[np.ndarray]]] = {
    "rotate_block": rotate_block,
    "push_block": push_block,
    "move_slider": move_slider,
    "move_drawer": move_drawer,
    "lift_block": lift_block,
    "place_block": place_block,
    "stack_block": stack_block,
    "unstack_block": unstack_block,
    "toggle_light": toggle_light,
    "push_into_drawer": push_into_drawer,
}
