"""CALVIN's results table from a hand-made lerobot-eval eval_info.json."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
from eval_infos import eval_info

from gym_calvin.protocol.results import (
    calvin_table,
    chain_records,
    format_table,
    format_task_table,
    main,
    merged_chain_records,
    per_task_success,
    success_rates,
    task_suite_table,
)
from gym_calvin.protocol.task_specs import TASK_NAMES

INFO = eval_info(("long_horizon", 0, [2.0, 3.0, 5.0, 0.0]))
FOUR = [
    ("open_drawer", "turn_on_led", "lift_red_block_table", "place_in_drawer", "move_slider_left"),
    ("open_drawer", "turn_off_led", "lift_blue_block_table", "stack_block", "close_drawer"),
    ("turn_on_led", "open_drawer", "push_red_block_left", "lift_blue_block_slider", "place_in_slider"),
    ("open_drawer", "turn_on_led", "rotate_red_block_left", "move_slider_right", "lift_pink_block_table"),
]
CHAINS = FOUR * 250  # 1000 chain indices; chain i has the names FOUR[i % 4]


def test_episodes_map_to_chains_by_seed():
    # Seed 1000: episode i ran chain i; another seed shifts and wraps around 1000.
    assert chain_records(INFO) == [(0, 2), (1, 3), (2, 5), (3, 0)]
    shifted = eval_info(("long_horizon", 0, [2.0, 3.0, 5.0, 0.0]), seed=1998)
    assert chain_records(shifted) == [(998, 2), (999, 3), (0, 5), (1, 0)]
    # Without a seed the chain metric says which chain ran; a seed and a chain that disagree are refused.
    for episode in shifted["per_task"][0]["metrics"]["per_episode"]:
        episode["seed"] = None
    assert chain_records(shifted) == [(998, 2), (999, 3), (0, 5), (1, 0)]
    wrong = eval_info(("long_horizon", 0, [2.0]))
    wrong["per_task"][0]["metrics"]["per_episode"][0]["metrics"]["chain"] = 7.0
    with pytest.raises(ValueError, match="ran chain 7, but its seed 1000 gives chain 0"):
        chain_records(wrong)


def test_success_rates_and_average_length():
    table = calvin_table(INFO, chains=CHAINS)
    # lengths 2, 3, 5, 0: at least 1 -> 3 of 4, at least 3 -> 2 of 4, all five -> 1 of 4.
    assert table["success_rates"] == [0.75, 0.75, 0.5, 0.25, 0.25]
    assert table["avg_len"] == 2.5 and table["n_chains"] == 4
    # Lengths 2, 3, 5, 0: sample variance 13 / 3, over 4 chains.
    assert table["avg_len_se"] == pytest.approx((13 / 3 / 4) ** 0.5)
    assert success_rates([5] * 3) == [1.0] * 5


def test_per_task_rates_count_attempts_up_to_the_first_failure():
    rates = calvin_table(INFO, chains=CHAINS)["per_task"]
    # open_drawer: attempted in all four chains, failed only where it came first in the 0-length chain.
    assert rates["open_drawer"] == {"attempts": 4, "successes": 3, "rate": 0.75}
    # lift_red_block_table: reached by chain 0 (completed 2, so failed there as third task).
    assert rates["lift_red_block_table"] == {"attempts": 1, "successes": 0, "rate": 0.0}
    assert rates["turn_on_led"] == {"attempts": 2, "successes": 2, "rate": 1.0}  # chain 3 never got to it
    assert "move_slider_right" not in rates  # never reached
    assert per_task_success([(FOUR[2], 5)])["place_in_slider"]["rate"] == 1.0


def test_per_task_rates_follow_the_seed():
    # With seed 1001 the same four results belong to chains 1, 2, 3, 0.
    rates = calvin_table(eval_info(("long_horizon", 0, [2.0, 3.0, 5.0, 0.0]), seed=1001), chains=CHAINS)["per_task"]
    assert rates["turn_off_led"] == {"attempts": 1, "successes": 1, "rate": 1.0}  # chain 1 completed 2
    assert rates["lift_blue_block_table"] == {"attempts": 1, "successes": 0, "rate": 0.0}
    assert rates["lift_blue_block_slider"] == {"attempts": 1, "successes": 0, "rate": 0.0}  # chain 2 completed 3
    assert calvin_table(INFO, chains=CHAINS)["per_task"]["lift_blue_block_slider"]["rate"] == 1.0  # it completed 5
    assert rates["turn_on_led"] == {"attempts": 2, "successes": 2, "rate": 1.0}  # chains 2 and 3; 0 failed first


def test_bad_input():
    with pytest.raises(ValueError, match="suites present: \\['other'\\]"):
        chain_records(eval_info(("other", 0, [1.0])))
    with pytest.raises(ValueError, match="completed 2.5 subtasks"):
        chain_records(eval_info(("long_horizon", 0, [2.5])))
    with pytest.raises(ValueError, match="completed 6.0 subtasks"):
        chain_records(eval_info(("long_horizon", 0, [6.0])))
    with pytest.raises(ValueError, match="per_task"):
        chain_records({"overall": {}})
    old = eval_info(("long_horizon", 0, [1.0]))
    del old["per_task"][0]["metrics"]["per_episode"]
    with pytest.raises(ValueError, match="no per_episode list: eval_info.json from LeRobot 0.7"):
        chain_records(old)
    other_env = eval_info(("long_horizon", 0, [1.0]))
    other_env["per_task"][0]["metrics"]["per_episode"][0]["metrics"] = {}
    with pytest.raises(ValueError, match="no metrics.completed_subtasks"):
        chain_records(other_env)
    with pytest.raises(ValueError, match="chain indices \\[1, 2, 3\\]"):
        calvin_table(INFO, chains=FOUR[:1])
    with pytest.raises(ValueError, match="task_id 34"):
        task_suite_table(eval_info(("all_tasks", 34, [1.0])))
    with pytest.raises(ValueError, match="task_id 1 of suite 'open_drawer'"):
        task_suite_table(eval_info(("open_drawer", 1, [1.0])))


def test_format_table_is_markdown_with_the_numbers():
    text = format_table(calvin_table(INFO, chains=CHAINS))
    lines = text.splitlines()
    assert lines[0].startswith("| Chains | SR 1 |") and lines[0].endswith("Avg. Len. | Std. err. |")
    assert lines[2] == "| 4 | 75.0% | 75.0% | 50.0% | 25.0% | 25.0% | 2.50 | 1.04 |"
    assert "| open_drawer | 75.0% | 4 |" in lines


def tasks_info() -> dict:
    """A single-task suite run: open_drawer 2 of 2, close_drawer 0 of 2, lift_red_block_table 1 of 2."""
    ids = [TASK_NAMES.index(name) for name in ("open_drawer", "close_drawer", "lift_red_block_table")]
    info = eval_info(*(("all_tasks", task_id, [0.0, 0.0]) for task_id in ids))
    for entry, successes in zip(info["per_task"], ([True, True], [False, False], [False, True]), strict=True):
        entry["metrics"]["successes"] = successes
    return info


def test_task_suite_table_names_tasks_by_id_and_averages_over_tasks():
    table = task_suite_table(tasks_info())
    assert table["per_task"]["open_drawer"] == {"episodes": 2, "successes": 2, "rate": 1.0}
    assert table["per_task"]["close_drawer"]["rate"] == 0.0
    assert table["per_task"]["lift_red_block_table"]["rate"] == 0.5
    assert table["n_tasks"] == 3 and table["mean_rate"] == pytest.approx(0.5)
    lines = format_task_table(table).splitlines()
    assert "| open_drawer | 100.0% | 2 |" in lines and lines[-1] == "| mean over 3 tasks | 50.0% | |"
    # A comma-separated --env.task gives a suite per task, named after it: the same table.
    by_name = tasks_info()
    for entry in by_name["per_task"]:
        entry["task_group"] = TASK_NAMES[entry["task_id"]]
    assert task_suite_table(by_name) == table


def test_cli_prints_the_task_table_and_writes_a_png(tmp_path, capsys):
    path = tmp_path / "eval_info.json"
    path.write_text(json.dumps(tasks_info()))
    plot = tmp_path / "tasks.png"
    main([str(path), "--plot", str(plot)])
    out = capsys.readouterr().out
    assert "| close_drawer | 0.0% | 2 |" in out and str(plot) in out
    assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    path.write_text(json.dumps(eval_info(("other", 0, [1.0]))))
    with pytest.raises(SystemExit):
        main([str(path)])
    assert "error: eval_info has no 'long_horizon' or single-task per_task entries" in capsys.readouterr().err


def test_cli_names_a_missing_file_without_a_traceback(tmp_path):
    command = [sys.executable, "-m", "gym_calvin.protocol.results", str(tmp_path / "missing.json")]
    out = subprocess.run(command, capture_output=True, text=True, timeout=120)
    assert out.returncode == 2 and "Traceback" not in out.stderr
    assert "missing.json: no such file" in out.stderr


def chains(seed: int, rewards: list[float]) -> dict:
    return eval_info(("long_horizon", 0, rewards), seed=seed)


def test_shards_of_the_chains_merge_into_one_table():
    first, second = chains(1000, [2.0, 3.0]), chains(1002, [5.0, 0.0])
    merged = merged_chain_records([second, first])
    assert sorted(merged) == [(0, 2), (1, 3), (2, 5), (3, 0)]
    assert sorted(merged) == sorted(chain_records(INFO))  # the same as one run of all four
    wrapped = merged_chain_records([chains(1998, [2.0, 3.0]), chains(2000, [5.0, 0.0])])  # 998, 999, then 0, 1
    assert sorted(index for index, _ in wrapped) == [0, 1, 998, 999]


def test_overlapping_or_missing_shards_are_refused():
    with pytest.raises(ValueError, match="chain 1 is in shard 0 and in shard 1: the shards overlap"):
        merged_chain_records([chains(1000, [2.0, 3.0]), chains(1001, [2.0, 3.0])])
    with pytest.raises(ValueError, match="leave 2 chains out.*chains 2, 3"):
        merged_chain_records([chains(1000, [2.0, 3.0]), chains(1004, [2.0, 3.0])])


def test_cli_merges_shards(tmp_path, capsys):
    paths = []
    for seed, rewards in ((1000, [2.0, 3.0]), (1002, [5.0, 0.0])):
        paths.append(tmp_path / f"shard{seed}.json")
        paths[-1].write_text(json.dumps(chains(seed, rewards)))
    main([str(p) for p in paths])
    assert "| 4 | 75.0% |" in capsys.readouterr().out


def test_cli_ends_quietly_when_its_reader_stops_early(tmp_path):
    """As under `| head`: the reader closes the pipe before the table is written."""
    path = tmp_path / "eval_info.json"
    path.write_text(json.dumps(tasks_info()))
    command = [sys.executable, "-m", "gym_calvin.protocol.results", str(path)]
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    process.stdout.close()  # the command is still starting up: it has not printed anything yet
    stderr = process.stderr.read().decode()
    assert process.wait(timeout=60) == 1
    assert "Traceback" not in stderr and "BrokenPipeError" not in stderr, stderr
