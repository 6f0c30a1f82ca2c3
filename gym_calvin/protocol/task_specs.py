"""The one table of CALVIN's 34 tasks: each task's family, the family's arguments and its category.

Every module that knows about tasks reads this table: the oracles (`protocol.tasks`), the symbolic
model of the chains (`protocol.chains`), the language (`protocol.language`, keyed by name) and the
play agent's plans (`play.plans`), each with one function per family. Adding a task is one row here
plus, if it is of a new family, one function in each of those registries.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from gym_calvin.sim.state import BLOCK_COLORS

FAMILIES = (
    "rotate_block",  # color, direction ("right" clockwise, "left")
    "push_block",  # color, direction ("right" = +x, "left")
    "move_slider",  # direction ("left" = +q, "right")
    "move_drawer",  # direction ("open" = +q, "close")
    "lift_block",  # color, surface ("table", "slider", "drawer")
    "place_block",  # surface ("slider", "drawer")
    "stack_block",
    "unstack_block",
    "toggle_light",  # light ("lightbulb", "led"), on (bool)
    "push_into_drawer",
)


@dataclass(frozen=True)
class TaskSpec:
    name: str
    family: str
    category: int  # CALVIN's task category (multistep_sequences.py `task_categories`): a chain never repeats one
    args: dict[str, object] = field(default_factory=dict)


def _specs() -> tuple[TaskSpec, ...]:
    """The tasks in CALVIN's order (calvin_models/calvin_agent/evaluation/multistep_sequences.py
    `tasks`): the chain generator draws task indices into this order, so it is part of the benchmark."""
    specs = []
    for family, verb in (("rotate_block", "rotate"), ("push_block", "push")):
        for color in BLOCK_COLORS:
            for direction in ("right", "left"):
                specs.append(
                    TaskSpec(f"{verb}_{color}_block_{direction}", family, 1, dict(color=color, direction=direction))
                )
    specs += [
        TaskSpec("move_slider_left", "move_slider", 2, dict(direction="left")),
        TaskSpec("move_slider_right", "move_slider", 2, dict(direction="right")),
        TaskSpec("open_drawer", "move_drawer", 3, dict(direction="open")),
        TaskSpec("close_drawer", "move_drawer", 3, dict(direction="close")),
    ]
    for color in BLOCK_COLORS:
        for surface, category in (("table", 4), ("slider", 5), ("drawer", 6)):
            specs.append(
                TaskSpec(f"lift_{color}_block_{surface}", "lift_block", category, dict(color=color, surface=surface))
            )
    specs += [
        TaskSpec("place_in_slider", "place_block", 7, dict(surface="slider")),
        TaskSpec("place_in_drawer", "place_block", 7, dict(surface="drawer")),
        TaskSpec("stack_block", "stack_block", 10),
        TaskSpec("unstack_block", "unstack_block", 11),
    ]
    for light in ("lightbulb", "led"):
        for on in (True, False):
            specs.append(TaskSpec(f"turn_{'on' if on else 'off'}_{light}", "toggle_light", 8, dict(light=light, on=on)))
    specs.append(TaskSpec("push_into_drawer", "push_into_drawer", 9))
    return tuple(specs)


TASK_SPECS: dict[str, TaskSpec] = {spec.name: spec for spec in _specs()}
TASK_NAMES: tuple[str, ...] = tuple(TASK_SPECS)


def check_task_name(task: str) -> None:
    if task not in TASK_SPECS:
        raise ValueError(f"unknown CALVIN task {task!r}; valid tasks: {', '.join(TASK_NAMES)}")


def task_spec(task: str) -> TaskSpec:
    check_task_name(task)
    return TASK_SPECS[task]
