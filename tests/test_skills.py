"""The per-skill table of the main job's report: windows of play data, single tasks and chains."""

import pandas as pd

from gym_calvin.data.dataset import LANGUAGE_ANNOTATIONS_PATH
from gym_calvin.protocol.task_specs import TASK_NAMES
from mdt_jobs.skills import format_skills, skill_of, skill_rows, windows_per_task


def write_windows(root, task_names, lengths):
    """A window file: window i starts at frame 100 i and spans lengths[i] frames."""
    path = root / LANGUAGE_ANNOTATIONS_PATH
    path.parent.mkdir(parents=True)
    n = len(task_names)
    pd.DataFrame(
        {
            "window_index": range(n),
            "episode_index": [0] * n,
            "start_index": [100 * i for i in range(n)],
            "end_index": [100 * i + length - 1 for i, length in enumerate(lengths)],
            "task_name": task_names,
            "sentence": [f"do {name}" for name in task_names],
        }
    ).to_parquet(path)


def test_every_task_has_a_skill_and_the_lights_are_apart():
    skills = {task: skill_of(task) for task in TASK_NAMES}
    assert skills["rotate_pink_block_left"] == "rotate_block"
    assert skills["lift_blue_block_drawer"] == "lift_block"
    assert skills["turn_off_led"] == "toggle_led" != skills["turn_on_lightbulb"] == "toggle_lightbulb"
    assert len(set(skills.values())) == 11


def test_skill_rows_add_up_windows_episodes_and_attempts(tmp_path):
    write_windows(tmp_path, ["open_drawer", "close_drawer", "close_drawer", "stack_block"], [5, 3, 4, 7])
    windows = windows_per_task(tmp_path)
    assert windows["close_drawer"] == (2, 7) and windows["rotate_red_block_left"] == (0, 0)
    tasks = {
        "open_drawer": {"episodes": 5, "successes": 4},
        "close_drawer": {"episodes": 5, "successes": 5},
    }
    chains = {"open_drawer": {"attempts": 3, "successes": 1}, "stack_block": {"attempts": 2, "successes": 0}}
    rows = skill_rows(windows, tasks, chains)
    assert rows["move_drawer"] == {
        "tasks": 2,
        "windows": 3,
        "frames": 12,
        "solo": 9,
        "solo_n": 10,
        "chain": 1,
        "chain_n": 3,
    }
    assert rows["stack_block"]["windows"] == 1 and rows["stack_block"]["chain_n"] == 2
    assert list(rows)[0] == "rotate_block"  # CALVIN's task order
    table = format_skills(rows)
    assert "| move_drawer | 2 | 3 | 2 | 6 | 9/10 (90%) | 1/3 (33%) |" in table
    assert "| rotate_block | 6 | 0 | 0 | 0 | - | - |" in table


def test_a_dataset_without_the_window_file_leaves_the_windows_unknown(tmp_path):
    assert windows_per_task(tmp_path) is None
    table = format_skills(skill_rows(None, {"open_drawer": {"episodes": 5, "successes": 2}}, {}))
    assert "| move_drawer | 2 | - | - | - | 2/5 (40%) | - |" in table
