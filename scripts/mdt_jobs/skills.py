"""Per skill: how much of the play data teaches it and how often the policy does it, alone and in chains.

A skill is a task family of `gym_calvin.protocol.task_specs` (the lights apart: the switch slides,
the button is pressed). Reading the three columns side by side tells a skill the policy does not see
enough of (few windows) from one it sees but does not learn (many windows, low success), and one it
does alone but not after other tasks (single tasks high, chains low). The main job appends the table to
its results.md.
"""

from __future__ import annotations

from pathlib import Path

from gym_calvin.data.dataset import read_language_annotations
from gym_calvin.protocol.task_specs import TASK_SPECS


def skill_of(task: str) -> str:
    """The skill of one of CALVIN's 34 tasks: its family, the two lights apart."""
    spec = TASK_SPECS[task]
    return f"toggle_{spec.args['light']}" if spec.family == "toggle_light" else spec.family


def windows_per_task(dataset: Path) -> dict[str, tuple[int, int]] | None:
    """(labelled windows, frames in them) per task in a play dataset, (0, 0) for a task without any;
    None for a dataset without the play data's window file (`meta/language_annotations.parquet`)."""
    try:
        annotations = read_language_annotations(dataset)
    except FileNotFoundError:
        return None
    frames = (annotations["end_index"] - annotations["start_index"] + 1).groupby(annotations["task_name"])
    counts, totals = frames.size(), frames.sum()
    return {task: (int(counts.get(task, 0)), int(totals.get(task, 0))) for task in TASK_SPECS}


COUNTS = ("tasks", "windows", "frames", "solo", "solo_n", "chain", "chain_n")


def skill_rows(windows: dict[str, tuple[int, int]] | None, tasks: dict, chains: dict) -> dict[str, dict]:
    """Per skill, in the order of CALVIN's tasks: its tasks, windows and their frames (None where
    unknown), and successes over episodes or attempts, from `windows_per_task` and the per-task
    tables of `task_suite_table` / `calvin_table`."""
    rows: dict[str, dict] = {}
    for task in TASK_SPECS:
        row = rows.setdefault(skill_of(task), dict.fromkeys(COUNTS, 0))
        single, chained = tasks.get(task, {}), chains.get(task, {})
        row["tasks"] += 1
        if windows is None:
            row["windows"] = row["frames"] = None
        else:
            row["windows"] += windows[task][0]
            row["frames"] += windows[task][1]
        row["solo"] += single.get("successes", 0)
        row["solo_n"] += single.get("episodes", 0)
        row["chain"] += chained.get("successes", 0)
        row["chain_n"] += chained.get("attempts", 0)
    return rows


def _rate(successes: int, n: int) -> str:
    return f"{successes}/{n} ({100 * successes / n:.0f}%)" if n else "-"


def format_skills(rows: dict[str, dict]) -> str:
    """The per-skill table as markdown."""
    lines = [
        "| skill | tasks | windows | windows per task | labelled frames per task | single tasks | in the chains |",
        "|---|---|---|---|---|---|---|",
    ]
    for skill, row in rows.items():
        n = row["tasks"]
        known = row["windows"] is not None
        windows = f"{row['windows']} | {row['windows'] / n:.0f} | {row['frames'] / n:,.0f}" if known else "- | - | -"
        lines.append(
            f"| {skill} | {row['tasks']} | {windows} | {_rate(row['solo'], row['solo_n'])} "
            f"| {_rate(row['chain'], row['chain_n'])} |"
        )
    return "\n".join(lines)
