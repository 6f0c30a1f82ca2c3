"""Instructions for CALVIN's 34 tasks.

`EVAL_SENTENCES` are CALVIN's evaluation instructions, one per task, verbatim: they are part of
the benchmark protocol (mees/calvin calvin_models/conf/annotations/new_playtable_validation.yaml).
`TRAIN_SENTENCES` are this project's own paraphrases for labelling play data; none of them is an
evaluation sentence, so evaluating on `EVAL_SENTENCES` tests generalisation to unseen wording as
CALVIN does.
"""

from __future__ import annotations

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

_TRAIN_BLOCK_TEMPLATES = {
    "rotate_{color}_block_right": (
        "turn the {color} block clockwise",
        "spin the {color} block a quarter turn clockwise",
        "twist the {color} cube to the right",
        "rotate the {color} brick clockwise on the table",
        "give the {color} block a clockwise turn",
        "turn the {color} cube rightwards where it lies",
        "swivel the {color} block to the right",
        "make the {color} block face further right by turning it",
    ),
    "rotate_{color}_block_left": (
        "turn the {color} block counterclockwise",
        "spin the {color} block a quarter turn anticlockwise",
        "twist the {color} cube to the left",
        "rotate the {color} brick counterclockwise on the table",
        "give the {color} block an anticlockwise turn",
        "turn the {color} cube leftwards where it lies",
        "swivel the {color} block to the left",
        "make the {color} block face further left by turning it",
    ),
    "push_{color}_block_right": (
        "shove the {color} block to the right",
        "nudge the {color} cube rightwards along the table",
        "slide the {color} brick over to the right",
        "move the {color} block right without lifting it",
        "push the {color} cube toward the right side of the desk",
        "nudge the {color} block a short way rightwards",
        "drag the {color} block to the right across the table top",
        "give the {color} block a push to the right",
    ),
    "push_{color}_block_left": (
        "shove the {color} block to the left",
        "nudge the {color} cube leftwards along the table",
        "slide the {color} brick over to the left",
        "move the {color} block left without lifting it",
        "push the {color} cube toward the left side of the desk",
        "nudge the {color} block a short way leftwards",
        "drag the {color} block to the left across the table top",
        "give the {color} block a push to the left",
    ),
    "lift_{color}_block_table": (
        "pick the {color} block up off the table",
        "raise the {color} cube from the desk",
        "grab the {color} brick and hold it up",
        "take hold of the {color} block on the table and lift it",
        "pick up the {color} cube lying on the desk",
        "hoist the {color} block off the table top",
        "get the {color} block into the air",
        "collect the {color} block from the table",
    ),
    "lift_{color}_block_slider": (
        "pick the {color} block up out of the cabinet",
        "take the {color} cube off the cabinet shelf",
        "grab the {color} brick inside the sliding cupboard and raise it",
        "retrieve the {color} block from the shelf behind the sliding door",
        "pick up the {color} cube that sits in the cabinet",
        "get the {color} block out of the cupboard",
        "lift the {color} brick off the shelf",
        "fetch the {color} block from inside the cabinet",
    ),
    "lift_{color}_block_drawer": (
        "pick the {color} block up out of the drawer",
        "grab the {color} cube lying in the drawer",
        "retrieve the {color} brick from the open drawer",
        "lift the {color} block out of the drawer",
        "get the {color} cube out of the drawer",
        "fetch the {color} block from inside the drawer",
        "take hold of the {color} brick in the drawer and raise it",
        "remove the {color} block from the drawer",
    ),
}
_TRAIN_OTHER = {
    "move_slider_left": (
        "slide the cabinet door to the left",
        "move the sliding panel leftwards",
        "shift the cupboard door over to the left",
        "open the sliding door by moving it left",
        "push the cabinet's sliding door all the way left",
        "drag the sliding door toward the left",
        "move the door of the cabinet to the left",
        "slide the panel on the cupboard to the left end",
    ),
    "move_slider_right": (
        "slide the cabinet door to the right",
        "move the sliding panel rightwards",
        "shift the cupboard door over to the right",
        "move the sliding door right",
        "push the cabinet's sliding door all the way right",
        "drag the sliding door toward the right",
        "move the door of the cabinet to the right",
        "slide the panel on the cupboard to the right end",
    ),
    "open_drawer": (
        "open up the drawer in the desk",
        "pull the drawer out",
        "slide the drawer open",
        "grab the drawer handle and pull it toward you",
        "draw the drawer out of the desk",
        "pull on the handle so the drawer comes out",
        "get the drawer open",
        "extend the drawer",
    ),
    "close_drawer": (
        "close the drawer of the desk",
        "push the drawer in",
        "slide the drawer shut",
        "press the drawer back into the desk",
        "shut the drawer",
        "push on the handle until the drawer is closed",
        "get the drawer closed",
        "retract the drawer fully",
    ),
    "place_in_slider": (
        "put the block you hold into the cabinet",
        "set the held cube down on the cabinet shelf",
        "place the block in your gripper inside the sliding cupboard",
        "drop the block you are holding onto the shelf",
        "deposit the grasped cube in the cabinet",
        "leave the held block in the cupboard",
        "put the cube down inside the cabinet behind the sliding door",
        "release the block on the cabinet shelf",
    ),
    "place_in_drawer": (
        "put the block you hold into the drawer",
        "set the held cube down in the drawer",
        "place the block in your gripper inside the drawer",
        "drop the block you are holding into the drawer",
        "deposit the grasped cube in the open drawer",
        "leave the held block in the drawer",
        "put the cube down inside the drawer",
        "release the block into the drawer",
    ),
    "push_into_drawer": (
        "push the block off the table into the drawer",
        "shove the cube so that it drops into the drawer",
        "sweep the block over the edge into the open drawer",
        "slide the cube along the desk until it falls in the drawer",
        "nudge the block into the drawer below",
        "push the block from the table down into the drawer",
        "knock the cube into the drawer without picking it up",
        "move the block across the desk so it tumbles into the drawer",
    ),
    "stack_block": (
        "set the block in your hand onto a different block",
        "place the cube you hold onto the other block",
        "stack the block in your gripper on a second block",
        "set the grasped cube down on top of a block",
        "build a tower by putting the held block on another one",
        "place the block you carry on top of the other cube",
        "pile the held cube onto a block",
        "put one block on top of another",
    ),
    "unstack_block": (
        "take the top block off the stack",
        "lift the upper cube off the other block",
        "break up the pile of two blocks",
        "remove the block sitting on top of the other one",
        "take apart the stack of blocks",
        "pick the top cube off the tower",
        "get the upper block down from the stack",
        "separate the stacked cubes",
    ),
    "turn_on_lightbulb": (
        "flip the switch up to light the bulb",
        "switch the lamp on",
        "turn the light bulb on",
        "push the switch so the bulb lights up",
        "make the yellow lamp shine",
        "move the switch to turn the lamp on",
        "light up the bulb",
        "switch on the yellow light",
    ),
    "turn_off_lightbulb": (
        "flip the switch down to darken the bulb",
        "switch the lamp off",
        "turn the light bulb off",
        "push the switch so the bulb goes dark",
        "make the yellow lamp stop shining",
        "move the switch to turn the lamp off",
        "put out the bulb",
        "switch off the yellow light",
    ),
    "turn_on_led": (
        "press the button to light the green light",
        "push the button so the led comes on",
        "turn the green led on",
        "switch on the led with the button",
        "hit the button to make the green lamp glow",
        "light up the led",
        "press the button down so the green light turns on",
        "make the led shine by pressing the button",
    ),
    "turn_off_led": (
        "press the button to darken the green light",
        "push the button so the led goes out",
        "turn the green led off",
        "switch off the led with the button",
        "hit the button to make the green lamp stop glowing",
        "put out the led",
        "press the button down so the green light turns off",
        "make the led go dark by pressing the button",
    ),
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
TRAIN_SENTENCES: dict[str, tuple[str, ...]] = _expand(_TRAIN_BLOCK_TEMPLATES, _TRAIN_OTHER)


def eval_sentence(task: str) -> str:
    """CALVIN's evaluation instruction for `task`."""
    check_task_name(task)
    return EVAL_SENTENCES[task]
