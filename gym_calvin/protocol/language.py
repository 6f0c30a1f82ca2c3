"""Instructions for CALVIN's 34 tasks.

`EVAL_SENTENCES` are CALVIN's evaluation instructions, one per task, verbatim: they are part of
the benchmark protocol (mees/calvin calvin_models/conf/annotations/new_playtable_validation.yaml).
`TRAIN_SENTENCES` are this project's own paraphrases for labelling play data (`protocol.paraphrases`,
16 per task); none of them is an evaluation sentence, so evaluating on `EVAL_SENTENCES` tests
generalisation to unseen wording as CALVIN does.
"""

from __future__ import annotations

from gym_calvin.protocol.paraphrases import TRAIN_BLOCK_TEMPLATES, TRAIN_OTHER
from gym_calvin.protocol.task_specs import TASK_NAMES, check_task_name
from gym_calvin.sim.state import BLOCK_COLORS

# Tasks whose evaluation sentence names a block colour, as templates over {color}.
_EVAL_BLOCK_TEMPLATES = {
    "rotate_{color}_block_right": "take the {color} block and rotate it to the right",
    "rotate_{color}_block_left": "take the {color} block and rotate it to the left",
    "push_{color}_block_right": "go push the {color} block right",
    "push_{color}_block_left": "go push the {color} block left",
    "lift_{color}_block_table": "grasp and lift the {color} block",
    "lift_{color}_block_slider": "lift the {color} block from the sliding cabinet",
    "lift_{color}_block_drawer": "Take the {color} block from the drawer",
}
_EVAL_OTHER = {
    "move_slider_left": "push the sliding door to the left side",
    "move_slider_right": "push the sliding door to the right side",
    "open_drawer": "pull the handle to open the drawer",
    "close_drawer": "push the handle to close the drawer",
    "place_in_slider": "store the grasped block in the sliding cabinet",
    "place_in_drawer": "store the grasped block in the drawer",
    "push_into_drawer": "slide the block that it falls into the drawer",
    "stack_block": "stack the grasped block",
    "unstack_block": "remove the stacked block",
    "turn_on_lightbulb": "use the switch to turn on the light bulb",
    "turn_off_lightbulb": "use the switch to turn off the light bulb",
    "turn_on_led": "press the button to turn on the led light",
    "turn_off_led": "press the button to turn off the led light",
}


def _expand(block_templates: dict, other: dict) -> dict:
    expanded = {}
    for template, value in block_templates.items():
        for color in BLOCK_COLORS:
            if isinstance(value, str):
                expanded[template.format(color=color)] = value.format(color=color)
            else:
                expanded[template.format(color=color)] = tuple(s.format(color=color) for s in value)
    expanded.update(other)
    return {task: expanded[task] for task in TASK_NAMES}


EVAL_SENTENCES: dict[str, str] = _expand(_EVAL_BLOCK_TEMPLATES, _EVAL_OTHER)
TRAIN_SENTENCES: dict[str, tuple[str, ...]] = _expand(TRAIN_BLOCK_TEMPLATES, TRAIN_OTHER)


def eval_sentence(task: str) -> str:
    """CALVIN's evaluation instruction for `task`."""
    check_task_name(task)
    return EVAL_SENTENCES[task]
