"""CALVIN's results table from a hand-made lerobot-eval eval_info.json."""

from __future__ import annotations

import json

import pytest

from gym_calvin.results import (
    calvin_table,
    chain_lengths,
    format_table,
    main,
    per_task_success,
    success_rates,
)


def eval_info(*groups: tuple[str, int, list[float]]) -> dict:
    """The shape lerobot-eval writes: per_task entries with per-episode metric lists."""
    return {
        "per_task": [
            {
                "task_group": group,
                "task_id": task_id,
                "metrics": {
                    "sum_rewards": rewards,
                    "max_rewards": [min(r, 1.0) for r in rewards],
                    "successes": [r == 5 for r in rewards],
                    "video_paths": [],
                },
            }
            for group, task_id, rewards in groups
        ],
        "overall": {"avg_sum_reward": 0.0, "n_episodes": sum(len(r) for _, _, r in groups)},
    }


# Entries out of task_id order, as parallel evaluation can write them.
INFO = eval_info(("calvin", 1, [5.0, 0.0]), ("calvin", 0, [2.0, 3.0]))
CHAINS = [
    ("open_drawer", "turn_on_led", "lift_red_block_table", "place_in_drawer", "move_slider_left"),
    ("open_drawer", "turn_off_led", "lift_blue_block_table", "stack_block", "close_drawer"),
    ("turn_on_led", "open_drawer", "push_red_block_left", "lift_blue_block_slider", "place_in_slider"),
    ("open_drawer", "turn_on_led", "rotate_red_block_left", "move_slider_right", "lift_pink_block_table"),
]


def test_chain_lengths_follow_task_id_order():
    assert chain_lengths(INFO) == [2, 3, 5, 0]


def test_success_rates_and_average_length():
    table = calvin_table(INFO)
    # lengths 2, 3, 5, 0: at least 1 -> 3 of 4, at least 3 -> 2 of 4, all five -> 1 of 4.
    assert table["success_rates"] == [0.75, 0.75, 0.5, 0.25, 0.25]
    assert table["avg_len"] == 2.5 and table["n_chains"] == 4
    assert success_rates([5] * 3) == [1.0] * 5


def test_per_task_rates_count_attempts_up_to_the_first_failure():
    table = calvin_table(INFO, chains=CHAINS)
    rates = table["per_task"]
    # open_drawer: attempted in all four chains, failed only where it came first in the 0-length chain.
    assert rates["open_drawer"] == {"attempts": 4, "successes": 3, "rate": 0.75}
    # lift_red_block_table: reached by chain 0 (completed 2, so failed there as third task).
    assert rates["lift_red_block_table"] == {"attempts": 1, "successes": 0, "rate": 0.0}
    assert rates["turn_on_led"] == {"attempts": 2, "successes": 2, "rate": 1.0}  # chain 3 never got to it
    assert "move_slider_right" not in rates  # never reached
    assert per_task_success([(CHAINS[2], 5)])["place_in_slider"]["rate"] == 1.0


def test_suite_filter_and_bad_input():
    mixed = eval_info(("calvin", 0, [4.0]), ("other", 0, [1.0, 1.0]))
    assert calvin_table(mixed, suite="other")["avg_len"] == 1.0
    with pytest.raises(ValueError, match="suites present: \\['calvin', 'other'\\]"):
        chain_lengths(mixed, suite="missing")
    with pytest.raises(ValueError, match="sum reward 2.5"):
        chain_lengths(eval_info(("calvin", 0, [2.5])))
    with pytest.raises(ValueError, match="sum reward 6.0"):
        chain_lengths(eval_info(("calvin", 0, [6.0])))
    with pytest.raises(ValueError, match="per_task"):
        chain_lengths({"overall": {}})
    with pytest.raises(ValueError, match="only 1 chains"):
        calvin_table(INFO, chains=CHAINS[:1])


def test_format_table_is_markdown_with_the_numbers():
    text = format_table(calvin_table(INFO, chains=CHAINS))
    lines = text.splitlines()
    assert lines[0].startswith("| Chains | SR 1 |") and lines[0].endswith("Avg. Len. |")
    assert lines[2] == "| 4 | 75.0% | 75.0% | 50.0% | 25.0% | 25.0% | 2.50 |"
    assert "| open_drawer | 75.0% | 4 |" in lines


def test_cli_prints_the_table_and_writes_a_png(tmp_path, capsys):
    path = tmp_path / "eval_info.json"
    path.write_text(json.dumps(INFO))
    plot = tmp_path / "sr.png"
    main([str(path), "--plot", str(plot)])
    out = capsys.readouterr().out
    assert "| 4 | 75.0% |" in out and str(plot) in out
    assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
