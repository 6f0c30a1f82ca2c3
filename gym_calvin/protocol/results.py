"""CALVIN's results tables from lerobot-eval's `eval_info.json` (LeRobot 0.7).

Long-horizon run (suite "long_horizon"): each episode's `metrics` hold its chain's completed
subtasks (`completed_subtasks`, 0-5, the subtasks done before the first failure) and its chain
index (`chain`), and its `seed` gives the chain too: episode i of lerobot-eval runs with seed
`--seed + i`, and the env runs chain `seed % 1000` (`gym_calvin.protocol.chains.chain_index`). From
those CALVIN reports SR(k), the fraction of chains with at least k completed subtasks, and the
average length, their mean. A subtask is attempted when every earlier one in its chain succeeded,
and succeeds when the chain got past it.

Single-task runs (suite "all_tasks", or a suite per task named after it): task_id is the index in
`TASK_NAMES`; the table gives each task's success rate and their mean. Image-goal runs flag unreached
goal images only in the env's info (`goal_reached`), which eval_info.json does not keep.

    python -m gym_calvin.protocol.results outputs/eval/eval_info.json [--plot sr.png]

Chains evaluated in shards (`--seed=1000 --eval.n_episodes=250` on one machine, `--seed=1250` on the
next, ...) merge into one table: pass every shard's eval_info.json; chains evaluated twice, or missing
between the shards, are refused.

    python -m gym_calvin.protocol.results s0/eval_info.json s1/eval_info.json
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from collections.abc import Iterable, Sequence
from pathlib import Path

from gym_calvin.protocol.chains import CHAIN_LENGTH, LONG_HORIZON, NUM_EVAL_CHAINS, chain_index, get_sequences
from gym_calvin.protocol.task_specs import TASK_NAMES

# lerobot-eval groups eval_info.json's per_task entries by suite: the parts of --env.task.
CHAIN_SUITE = LONG_HORIZON
ALL_TASKS_SUITE = "all_tasks"
TASK_SUITES = (ALL_TASKS_SUITE, *TASK_NAMES)
DEFAULT_SEED = 1000  # lerobot-eval's default --seed
COMPLETED = "completed_subtasks"  # the episode metrics the env reports (gym_calvin.lerobot_sim)
CHAIN = "chain"


def _entries(eval_info: dict, suites: Iterable[str]) -> list[dict]:
    """`per_task` entries of the given suites, in (suite, task_id) order."""
    if "per_task" not in eval_info:
        raise ValueError("eval_info has no 'per_task' list; pass the dict lerobot-eval writes to eval_info.json")
    suites = set(suites)
    entries = [e for e in eval_info["per_task"] if e["task_group"] in suites]
    if not entries:
        groups = sorted({e["task_group"] for e in eval_info["per_task"]})
        raise ValueError(f"no per_task entries for suites {sorted(suites)[:3]}...; suites present: {groups}")
    return sorted(entries, key=lambda e: (e["task_group"], e["task_id"]))


def _episodes(entry: dict) -> list[dict]:
    episodes = entry["metrics"].get("per_episode")
    if episodes is None:
        raise ValueError(
            f"{entry['task_group']}/{entry['task_id']} has no per_episode list: eval_info.json from LeRobot 0.7 or "
            "newer keeps each episode's seed and metrics, which CALVIN's table needs"
        )
    return episodes


def episode_record(episode: dict, where: str) -> tuple[int, int]:
    """(chain index, completed subtasks) of one per_episode entry of a chain run."""
    metrics = episode.get("metrics") or {}
    if COMPLETED not in metrics:
        raise ValueError(f"{where} has no metrics.{COMPLETED}: was it evaluated with --env.type=calvin?")
    completed = round(metrics[COMPLETED])
    if abs(metrics[COMPLETED] - completed) > 1e-6 or not 0 <= completed <= CHAIN_LENGTH:
        raise ValueError(f"{where} completed {metrics[COMPLETED]} subtasks; a chain has 0..{CHAIN_LENGTH}")
    seed = episode.get("seed")
    chain = None if seed is None else chain_index(seed)
    if CHAIN in metrics:
        if chain is not None and round(metrics[CHAIN]) != chain:
            raise ValueError(f"{where} ran chain {metrics[CHAIN]:.0f}, but its seed {seed} gives chain {chain}")
        chain = round(metrics[CHAIN])
    if chain is None:
        raise ValueError(f"{where} has neither a seed nor metrics.{CHAIN}: its chain is unknown")
    return chain, completed


def chain_records(eval_info: dict) -> list[tuple[int, int]]:
    """(chain index, completed subtasks) per episode of the "long_horizon" suite."""
    records = []
    for entry in _entries(eval_info, [CHAIN_SUITE]):
        for episode in _episodes(entry):
            where = f"episode {episode.get('episode_ix')} of {entry['task_group']}/{entry['task_id']}"
            records.append(episode_record(episode, where))
    return records


def merged_chain_records(shards: Sequence[dict]) -> list[tuple[int, int]]:
    """`chain_records` of several lerobot-eval runs of the chains, as one run's. The shards must cover
    a contiguous run of chains (modulo 1000) once each."""
    if not shards:
        raise ValueError("no eval_info shards to merge")
    records: list[tuple[int, int]] = []
    shard_of: dict[int, int] = {}
    first: int | None = None
    for shard, eval_info in enumerate(shards):
        for index, completed in chain_records(eval_info):
            if index in shard_of:
                raise ValueError(
                    f"chain {index} is in shard {shard_of[index]} and in shard {shard}: the shards overlap "
                    "(check each shard's --seed and --eval.n_episodes)"
                )
            first = index if first is None else first
            shard_of[index] = shard
            records.append((index, completed))
    # The run starts at the first chain of a shard that no other chain of the run precedes.
    starts = [index for index in shard_of if (index - 1) % NUM_EVAL_CHAINS not in shard_of]
    start = min(starts) if starts else first
    covered = {(index - start) % NUM_EVAL_CHAINS for index in shard_of}
    missing = sorted((start + k) % NUM_EVAL_CHAINS for k in range(len(shard_of)) if k not in covered)
    if missing:
        shown = ", ".join(map(str, missing[:10])) + (" ..." if len(missing) > 10 else "")
        raise ValueError(
            f"the shards leave {len(missing)} chains out between them (chains {shown}); evaluate those too "
            "or pass that shard"
        )
    return records


def standard_error(lengths: Sequence[int]) -> float:
    """The standard error of the average length: the chains' sample standard deviation over sqrt(n)
    (0 for a single chain)."""
    n = len(lengths)
    if n < 2:
        return 0.0
    mean = sum(lengths) / n
    return math.sqrt(sum((x - mean) ** 2 for x in lengths) / (n - 1) / n)


def success_rates(lengths: Sequence[int]) -> list[float]:
    """SR(1..5): the fraction of chains that completed at least k subtasks."""
    if not lengths:
        raise ValueError("no chains to score")
    return [sum(n >= k for n in lengths) / len(lengths) for k in range(1, CHAIN_LENGTH + 1)]


def per_task_success(records: Iterable[tuple[Sequence[str], int]]) -> dict[str, dict[str, float]]:
    """Per task: attempts, successes and rate over (chain task names, completed subtasks) records."""
    counts: dict[str, list[int]] = {}
    for tasks, completed in records:
        if len(tasks) != CHAIN_LENGTH or not 0 <= completed <= CHAIN_LENGTH:
            raise ValueError(f"a record needs {CHAIN_LENGTH} task names and 0..5 completed, got {tasks}, {completed}")
        for position, task in enumerate(tasks[: completed + 1]):
            attempts_successes = counts.setdefault(task, [0, 0])
            attempts_successes[0] += 1
            attempts_successes[1] += position < completed
    return {
        task: {"attempts": attempts, "successes": successes, "rate": successes / attempts}
        for task, (attempts, successes) in sorted(counts.items())
    }


def calvin_table(eval_info: dict, chains: Sequence[Sequence[str]] | None = None) -> dict:
    """CALVIN's table: n_chains, success_rates (SR 1..5), avg_len and per_task.

    `chains` gives the task names of each chain index (default: CALVIN's 1000 evaluation chains)."""
    return records_table(chain_records(eval_info), chains)


def records_table(records: Sequence[tuple[int, int]], chains: Sequence[Sequence[str]] | None = None) -> dict:
    """CALVIN's table of (chain index, completed subtasks) records (`calvin_table`)."""
    if chains is None:
        chains = [tasks for _, tasks in get_sequences()]
    missing = sorted({index for index, _ in records if index >= len(chains)})
    if missing:
        raise ValueError(f"chain indices {missing} have no task names ({len(chains)} chains given)")
    lengths = [completed for _, completed in records]
    return {
        "n_chains": len(lengths),
        "success_rates": success_rates(lengths),
        "avg_len": sum(lengths) / len(lengths),
        "avg_len_se": standard_error(lengths),
        "per_task": per_task_success((chains[index], completed) for index, completed in records),
    }


def task_suite_table(eval_info: dict) -> dict:
    """Single-task run: per task (by name) episodes, successes and rate; `mean_rate` over tasks."""
    per_task = {}
    for entry in _entries(eval_info, TASK_SUITES):
        suite, task_id = entry["task_group"], entry["task_id"]
        if not 0 <= task_id < len(TASK_NAMES) or suite not in (ALL_TASKS_SUITE, TASK_NAMES[task_id]):
            raise ValueError(
                f"task_id {task_id} of suite {suite!r} is not the index of one of the {len(TASK_NAMES)} tasks"
            )
        if TASK_NAMES[task_id] in per_task:
            raise ValueError(f"task {TASK_NAMES[task_id]} is evaluated twice in one eval_info")
        successes = [bool(s) for s in entry["metrics"]["successes"]]
        if not successes:
            raise ValueError(f"task {TASK_NAMES[task_id]} has no episodes")
        per_task[TASK_NAMES[task_id]] = {
            "episodes": len(successes),
            "successes": sum(successes),
            "rate": sum(successes) / len(successes),
        }
    rates = [row["rate"] for row in per_task.values()]
    return {"n_tasks": len(per_task), "mean_rate": sum(rates) / len(rates), "per_task": per_task}


def format_table(table: dict) -> str:
    """The chain table as markdown: SR(1..5) and average length, then per-task rates."""
    header = "| Chains | " + " | ".join(f"SR {k}" for k in range(1, CHAIN_LENGTH + 1)) + " | Avg. Len. | Std. err. |"
    lines = [
        header,
        "|" + "---|" * (CHAIN_LENGTH + 3),
        f"| {table['n_chains']} | "
        + " | ".join(f"{100 * sr:.1f}%" for sr in table["success_rates"])
        + f" | {table['avg_len']:.2f} | {table['avg_len_se']:.2f} |",
        "",
        "| Task | Success | Attempts |",
        "|---|---|---|",
    ]
    lines += [f"| {task} | {100 * row['rate']:.1f}% | {row['attempts']} |" for task, row in table["per_task"].items()]
    return "\n".join(lines)


def format_task_table(table: dict) -> str:
    """The single-task table as markdown: each task's success rate, then the mean over tasks."""
    lines = ["| Task | Success | Episodes |", "|---|---|---|"]
    lines += [f"| {task} | {100 * row['rate']:.1f}% | {row['episodes']} |" for task, row in table["per_task"].items()]
    lines.append(f"| mean over {table['n_tasks']} tasks | {100 * table['mean_rate']:.1f}% | |")
    return "\n".join(lines)


def plot_table(table: dict, path: str | Path) -> None:
    """A PNG bar plot: SR(1..5) for a chain table, and the per-task success rates."""
    from matplotlib.figure import Figure  # a figure without pyplot: no backend chosen for the caller

    per_task = table["per_task"]
    chains = "success_rates" in table
    n_plots = 2 if chains else 1
    fig = Figure(figsize=(6 * n_plots, max(4.0, 0.22 * len(per_task))))
    axes = fig.subplots(1, n_plots, squeeze=False)
    if chains:
        ax = axes[0, 0]
        ks = list(range(1, CHAIN_LENGTH + 1))
        bars = ax.bar(ks, [100 * sr for sr in table["success_rates"]], color="tab:blue")
        ax.bar_label(bars, fmt="%.1f")
        ax.set(
            xlabel="tasks completed in a row",
            ylabel="success rate (%)",
            ylim=(0, 105),
            xticks=ks,
            title=f"{table['n_chains']} chains, avg. len. {table['avg_len']:.2f}",
        )
    ax = axes[0, -1]
    names = list(per_task)
    ax.barh(names, [100 * per_task[n]["rate"] for n in names], color="tab:green")
    ax.invert_yaxis()
    title = "per task" if chains else f"{table['n_tasks']} tasks, mean {100 * table['mean_rate']:.1f}%"
    ax.set(xlabel="success rate (%)", xlim=(0, 100), title=title)
    ax.tick_params(axis="y", labelsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def read_eval_info(path: Path) -> dict:
    """An eval_info.json, or an error naming the file and what is wrong with it."""
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise ValueError(f"{path}: no such file (pass the eval_info.json that lerobot-eval wrote)") from None
    except (OSError, json.JSONDecodeError) as error:
        raise ValueError(f"{path}: not a readable eval_info.json ({error})") from None


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description="CALVIN's results tables from lerobot-eval's eval_info.json")
    parser.add_argument("eval_info", type=Path, nargs="+", help="eval_info.json, or one per shard of the chains")
    parser.add_argument("--plot", type=Path, help="also write a bar plot PNG here")
    args = parser.parse_args(argv)
    try:
        infos = [read_eval_info(path) for path in args.eval_info]
        table, text = _table(infos)
    except ValueError as error:
        parser.exit(2, f"error: {error}\n")
    print(text)
    if args.plot is not None:
        plot_table(table, args.plot)
        print(f"plot written to {args.plot}")


def _table(infos: Sequence[dict]) -> tuple[dict, str]:
    """The table of one eval_info (chains or single tasks), or of the chain shards, and its markdown."""
    suites = {entry["task_group"] for info in infos for entry in info.get("per_task", [])}
    if len(infos) > 1 and suites != {CHAIN_SUITE}:
        raise ValueError("only runs of the chains (--env.task=long_horizon) merge into one table")
    if CHAIN_SUITE in suites:
        table = calvin_table(infos[0]) if len(infos) == 1 else records_table(merged_chain_records(infos))
        return table, format_table(table)
    if suites & set(TASK_SUITES):
        table = task_suite_table(infos[0])
        return table, format_task_table(table)
    raise ValueError(
        f"eval_info has no {CHAIN_SUITE!r} or single-task per_task entries (suites present: {sorted(suites)}); "
        "pass the eval_info.json of a lerobot-eval run with --env.type=calvin"
    )


def run_cli() -> None:
    """`main` for the command line: a reader that stops early (`| head`) ends the command quietly."""
    try:
        main()
        sys.stdout.flush()  # the table is written here, inside the try, not at the interpreter's exit
    except BrokenPipeError:
        # Python flushes stdout once more at exit: point it at devnull so that flush cannot fail too.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        sys.exit(1)


if __name__ == "__main__":
    run_cli()
