"""CALVIN's long-horizon results table from lerobot-eval's `eval_info.json`.

The chain env gives reward +1 per completed subtask, so an episode's sum reward is the number of
subtasks its chain completed before the first failure (0-5). From those CALVIN reports SR(k), the
fraction of chains with at least k completed subtasks, and the average length, their mean.
Per-task success rates need each chain's task names: a subtask is attempted when every earlier
one in its chain succeeded, and succeeds when the chain got past it.

    python -m gym_calvin.results outputs/eval/eval_info.json [--calvin-chains] [--plot sr.png]
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Iterable, Sequence
from pathlib import Path

MAX_CHAIN_LENGTH = 5  # CALVIN chains have 5 subtasks


def chain_lengths(eval_info: dict, suite: str | None = None) -> list[int]:
    """Completed subtasks per episode, episodes in order of (task_group, task_id) then as run.

    `suite` keeps only the `per_task` entries of that task group.
    """
    if "per_task" not in eval_info:
        raise ValueError(
            "eval_info has no 'per_task' list; pass the dict lerobot-eval writes to eval_info.json"
        )
    entries = [e for e in eval_info["per_task"] if suite is None or e["task_group"] == suite]
    if not entries:
        groups = sorted({e["task_group"] for e in eval_info["per_task"]})
        raise ValueError(f"no per_task entries for suite {suite!r}; suites present: {groups}")
    lengths = []
    for entry in sorted(entries, key=lambda e: (e["task_group"], e["task_id"])):
        for episode, reward in enumerate(entry["metrics"]["sum_rewards"]):
            completed = round(reward)
            if abs(reward - completed) > 1e-6 or not 0 <= completed <= MAX_CHAIN_LENGTH:
                raise ValueError(
                    f"episode {episode} of {entry['task_group']}/{entry['task_id']} has sum reward {reward}; "
                    f"a chain episode's sum reward is its number of completed subtasks, 0..{MAX_CHAIN_LENGTH}"
                )
            lengths.append(completed)
    return lengths


def success_rates(lengths: Sequence[int]) -> list[float]:
    """SR(1..5): the fraction of chains that completed at least k subtasks."""
    if not lengths:
        raise ValueError("no chains to score")
    return [sum(n >= k for n in lengths) / len(lengths) for k in range(1, MAX_CHAIN_LENGTH + 1)]


def per_task_success(records: Iterable[tuple[Sequence[str], int]]) -> dict[str, dict[str, float]]:
    """Per task: attempts, successes and rate over (chain task names, completed subtasks) records."""
    counts: dict[str, list[int]] = {}
    for tasks, completed in records:
        if len(tasks) != MAX_CHAIN_LENGTH or not 0 <= completed <= MAX_CHAIN_LENGTH:
            raise ValueError(
                f"a record needs {MAX_CHAIN_LENGTH} task names and 0..5 completed, got {tasks}, {completed}"
            )
        for position, task in enumerate(tasks[: completed + 1]):
            attempts_successes = counts.setdefault(task, [0, 0])
            attempts_successes[0] += 1
            attempts_successes[1] += position < completed
    return {
        task: {"attempts": attempts, "successes": successes, "rate": successes / attempts}
        for task, (attempts, successes) in sorted(counts.items())
    }


def calvin_table(
    eval_info: dict, chains: Sequence[Sequence[str]] | None = None, suite: str | None = None
) -> dict:
    """CALVIN's table: n_chains, success_rates (SR 1..5), avg_len, and per_task when `chains` gives
    the task names of each episode's chain (in `chain_lengths` order)."""
    lengths = chain_lengths(eval_info, suite)
    table = {
        "n_chains": len(lengths),
        "success_rates": success_rates(lengths),
        "avg_len": sum(lengths) / len(lengths),
    }
    if chains is not None:
        if len(chains) < len(lengths):
            raise ValueError(f"{len(lengths)} episodes but only {len(chains)} chains to match them with")
        table["per_task"] = per_task_success(zip(chains, lengths))
    return table


def format_table(table: dict) -> str:
    """The table as markdown: SR(1..5) and average length, then per-task rates if present."""
    header = "| Chains | " + " | ".join(f"SR {k}" for k in range(1, MAX_CHAIN_LENGTH + 1)) + " | Avg. Len. |"
    lines = [
        header,
        "|" + "---|" * (MAX_CHAIN_LENGTH + 2),
        f"| {table['n_chains']} | "
        + " | ".join(f"{100 * sr:.1f}%" for sr in table["success_rates"])
        + f" | {table['avg_len']:.2f} |",
    ]
    if "per_task" in table:
        lines += ["", "| Task | Success | Attempts |", "|---|---|---|"]
        lines += [
            f"| {task} | {100 * row['rate']:.1f}% | {row['attempts']} |"
            for task, row in table["per_task"].items()
        ]
    return "\n".join(lines)


def plot_table(table: dict, path: str | Path) -> None:
    """A bar plot of SR(1..5) and, if present, the per-task success rates, written as PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    per_task = table.get("per_task", {})
    n_plots = 2 if per_task else 1
    fig, axes = plt.subplots(
        1, n_plots, figsize=(6 + 6 * (n_plots - 1), max(4.0, 0.22 * len(per_task))), squeeze=False
    )
    ax = axes[0, 0]
    ks = list(range(1, MAX_CHAIN_LENGTH + 1))
    bars = ax.bar(ks, [100 * sr for sr in table["success_rates"]], color="tab:blue")
    ax.bar_label(bars, fmt="%.1f")
    ax.set(
        xlabel="tasks completed in a row",
        ylabel="success rate (%)",
        ylim=(0, 105),
        xticks=ks,
        title=f"{table['n_chains']} chains, avg. len. {table['avg_len']:.2f}",
    )
    if per_task:
        ax = axes[0, 1]
        names = list(per_task)
        ax.barh(names, [100 * per_task[n]["rate"] for n in names], color="tab:green")
        ax.invert_yaxis()
        ax.set(xlabel="success rate (%)", xlim=(0, 100), title="per task")
        ax.tick_params(axis="y", labelsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description="CALVIN's results table from lerobot-eval's eval_info.json")
    parser.add_argument("eval_info", type=Path)
    parser.add_argument("--suite", help="only this task group of eval_info's per_task")
    parser.add_argument(
        "--calvin-chains",
        action="store_true",
        help="episode i ran chain i of CALVIN's evaluation chains; adds per-task success rates",
    )
    parser.add_argument("--plot", type=Path, help="also write a bar plot PNG here")
    args = parser.parse_args(argv)
    eval_info = json.loads(args.eval_info.read_text())
    chains = None
    if args.calvin_chains:
        from gym_calvin.sequences import get_sequences

        chains = [tasks for _, tasks in get_sequences()]
    table = calvin_table(eval_info, chains=chains, suite=args.suite)
    print(format_table(table))
    if args.plot is not None:
        plot_table(table, args.plot)
        print(f"plot written to {args.plot}")


if __name__ == "__main__":
    main()
