"""MDT's goal switches side by side: every row trained on the same play data for about the same
training time and evaluated alike (first 100 chains, 5 episodes of each task), one table and plot.

    .venv/bin/python scripts/ablations.py --output-dir outputs/ablations            # all rows
    .venv/bin/python scripts/ablations.py --rows language_only both --eval-seed 1500  # some, on validation chains

Each row is the main job (`scripts/main.py`) in <output-dir>/<row>/ on one dataset generated once in
<output-dir>/, so a finished row is skipped and an interrupted one continues where it stopped. Rows
train for the same time, not the same steps: a step with both goal passes costs about twice one with
language goals only (RESULTS.md: 3,000 and 6,000 such steps took the same minutes side by side), so
`--steps` is the language-only rows' count (the main job's) and the both-pass rows get half as many.
LeRobot's `multi_task_dit` is not a row yet: offline it needs a stand-in for its CLIP text tower.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from gym_calvin.data.dataset import ACTION_NAMES_OF_MODE
from gym_calvin.play.agent import LANGUAGE_WINDOWS
from gym_calvin.protocol.results import DEFAULT_SEED, calvin_table, task_suite_table

sys.path.insert(0, str(Path(__file__).resolve().parent))
import main as main_job  # noqa: E402  (scripts/ is not a package: the main job's own module)

# RESULTS.md, rungs 6 and 7: at the same training time, language only runs twice the steps of both goal
# passes, with CALVIN's windows and with the whole attempt as the window.
BOTH_PASSES_STEP_COST = 2.0

# Row name -> (goal modalities, MDTConfig fields, training seed).
ROWS: dict[str, tuple[str, list[str], int]] = {
    "language_only": ("language_only", [], 0),  # the main job's default: the labelled windows
    "language_only_seed_1": ("language_only", [], 1),
    "both": ("both", [], 0),  # MDT's objective: the language and goal-state passes, aligned
    "both_no_alignment": ("both", ["use_goal_alignment=false"], 0),
    "both_uniform_goals": ("both", ["goal_sampling=uniform"], 0),
}


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--output-dir", type=Path, default=Path("outputs/ablations"))
    parser.add_argument("--rows", nargs="+", choices=tuple(ROWS), default=list(ROWS))
    parser.add_argument("--frames", type=int, default=150_000, help="play-data frames (seed 0), shared by all rows")
    parser.add_argument("--steps", type=int, default=15_000, help="steps of the language-only rows")
    parser.add_argument("--chains", type=int, default=100)
    parser.add_argument("--task-episodes", type=int, default=5)
    parser.add_argument("--eval-seed", type=int, default=DEFAULT_SEED, help="1500: validation chains 500-599")
    parser.add_argument("--action-mode", choices=tuple(ACTION_NAMES_OF_MODE), default="relative")
    parser.add_argument("--language-windows", choices=LANGUAGE_WINDOWS, default="attempt")
    return parser.parse_args(argv)


def row_argv(args: argparse.Namespace, row: str, dataset: Path) -> list[str]:
    """The main job's arguments for one row."""
    goals, fields, seed = ROWS[row]
    steps = args.steps if goals == "language_only" else round(args.steps / BOTH_PASSES_STEP_COST)
    return [
        f"--output-dir={args.output_dir / row}",
        f"--dataset={dataset}",
        f"--goal-modalities={goals}",
        *(f"--policy-arg={field}" for field in fields),
        f"--steps={steps}",
        f"--seed={seed}",
        f"--chains={args.chains}",
        f"--task-episodes={args.task_episodes}",
        f"--eval-seed={args.eval_seed}",
        f"--action-mode={args.action_mode}",
        "--curve-checkpoints=0",
    ]


def row_result(job: argparse.Namespace) -> dict | None:
    """A row's numbers from its main job's evaluations and timings; None while it is unfinished."""
    paths = main_job.JobPaths.of(job)
    chains_path, tasks_path = paths.chains / "eval_info.json", paths.tasks / "eval_info.json"
    if not (chains_path.exists() and tasks_path.exists()):
        return None
    chains = calvin_table(json.loads(chains_path.read_text()), seed=job.eval_seed)
    tasks = task_suite_table(json.loads(tasks_path.read_text()))
    timings = json.loads((job.output_dir / "timings.json").read_text())
    return {
        "steps": job.steps,
        "success_rates": chains["success_rates"],
        "avg_len": chains["avg_len"],
        "task_success": tasks["mean_rate"],
        "training_minutes": timings["training"] / 60,
    }


def format_rows(results: dict[str, dict]) -> str:
    lines = [
        "| row | steps | training minutes | SR 1 / 2 / 3 / 4 / 5 | average length | single tasks |",
        "|---|---|---|---|---|---|",
    ]
    for row, r in results.items():
        rates = " / ".join(f"{100 * rate:.0f}%" for rate in r["success_rates"])
        lines.append(
            f"| {row} | {r['steps']:,} | {r['training_minutes']:.1f} | {rates} | {r['avg_len']:.2f} "
            f"| {100 * r['task_success']:.1f}% |"
        )
    return "\n".join(lines)


def plot_rows(results: dict[str, dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = list(results)
    fig, (left, right) = plt.subplots(1, 2, figsize=(10, 0.6 * len(rows) + 1.5), sharey=True)
    left.barh(rows, [results[r]["avg_len"] for r in rows])
    left.set_xlabel("average length (chains)")
    right.barh(rows, [100 * results[r]["task_success"] for r in rows])
    right.set_xlabel("single-task success (%)")
    left.invert_yaxis()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    args.output_dir.mkdir(parents=True, exist_ok=True)
    data_args = main_job.parse_args(
        [
            f"--output-dir={args.output_dir}",
            f"--frames={args.frames}",
            f"--action-mode={args.action_mode}",
            f"--language-windows={args.language_windows}",
            "--seed=0",
        ]
    )
    dataset = main_job.JobPaths.of(data_args).dataset  # named as the main job names its generated data
    if not dataset.exists():
        main_job.generate_play_data(data_args, dataset)
    for row in args.rows:
        argv_row = row_argv(args, row, dataset)
        print(f"== {row}: scripts/main.py {' '.join(argv_row)}", flush=True)
        main_job.main(argv_row)
    # Every finished row, also those of earlier calls with other --rows.
    results = {row: row_result(main_job.parse_args(row_argv(args, row, dataset))) for row in ROWS}
    results = {row: result for row, result in results.items() if result is not None}
    table = format_rows(results)
    (args.output_dir / "ablations.md").write_text(table + "\n")
    plot_rows(results, args.output_dir / "ablations.png")
    print(table)
    print(f"\ntable: {args.output_dir / 'ablations.md'}, plot: {args.output_dir / 'ablations.png'}")


if __name__ == "__main__":
    main()
