"""A learning curve: evaluate the saved checkpoints of a `lerobot-train` run on CALVIN.

    .venv/bin/python scripts/eval_checkpoints.py outputs/main/train_cpu_10000 --chains 50 --task-episodes 1

Each checkpoint (`checkpoints/<step>/pretrained_model`) runs the first N chains and, with
--task-episodes, every one of the 34 tasks through `lerobot-eval` (each skipped when its
`eval_info.json` exists); the script prints the average length, SR(1) and the single-task mean per
training step, writes them to `<run>/learning_curve.json` and plots them to `<run>/learning_curve.png`,
against training minutes where --train-minutes gives the run's training time (the main job does).
The main job (`scripts/main.py`) uses `evaluate` and `learning_curve` from here.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from gym_calvin.results import DEFAULT_SEED, calvin_table, task_suite_table  # noqa: E402

BIN = Path(sys.executable).parent


def run(command: list[str], log: Path, threads: int | None = None) -> None:
    """Run a command with its output in a log file; fail loudly with the log's tail."""
    print("$", " ".join(command), flush=True)
    env = dict(os.environ, OMP_NUM_THREADS=str(threads)) if threads else None
    with log.open("w") as f:
        process = subprocess.run(command, stdout=f, stderr=subprocess.STDOUT, env=env)
    if process.returncode != 0:
        raise SystemExit(f"command failed ({process.returncode}); see {log}:\n{log.read_text()[-3000:]}")


def evaluate(args, checkpoint: Path, task: str, n_episodes: int, out: Path, goal_type: str = "language") -> dict:
    """lerobot-eval of `checkpoint`; episode i of the chains runs CALVIN's chain (args.eval_seed + i) % 1000.

    `args` carries scene, cameras, device, eval_batch_size and eval_seed (main.py's arguments)."""
    if not (out / "eval_info.json").exists():
        obs_type = "pixels_agent_pos" if args.cameras else "state"
        run(
            [
                str(BIN / "lerobot-eval"),
                f"--policy.path={checkpoint}",
                f"--policy.device={args.device}",
                "--env.type=calvin",
                f"--env.task={task}",
                f"--env.scene={args.scene}",
                f"--env.obs_type={obs_type}",
                f"--env.goal_type={goal_type}",
                f"--eval.n_episodes={n_episodes}",
                f"--eval.batch_size={min(args.eval_batch_size, n_episodes)}",
                f"--seed={args.eval_seed}",
                f"--output_dir={out}",
            ],
            out.parent / f"{out.name}.log",
        )
    return json.loads((out / "eval_info.json").read_text())


def checkpoints(run_dir: Path) -> list[tuple[int, Path]]:
    """(step, pretrained_model dir) of every numbered checkpoint of a run, by step."""
    found = [
        (int(path.name), path / "pretrained_model")
        for path in (run_dir / "checkpoints").iterdir()
        if path.name.isdigit() and (path / "pretrained_model").is_dir()
    ]
    if not found:
        raise SystemExit(f"no checkpoints/<step>/pretrained_model under {run_dir}")
    return sorted(found)


def curve_point(step: int, chains_info: dict, tasks_info: dict | None, minutes: float | None, seed: int) -> dict:
    """One row of a learning curve from the chains' (evaluated with `seed`) and the single tasks' eval_info."""
    table = calvin_table(chains_info, seed=seed)
    row = {
        "step": step,
        "minutes": minutes,
        "chains": table["n_chains"],
        "sr1": table["success_rates"][0],
        "avg_len": table["avg_len"],
    }
    if tasks_info is not None:
        tasks = task_suite_table(tasks_info)
        row.update(task_episodes=min(r["episodes"] for r in tasks["per_task"].values()), task_mean=tasks["mean_rate"])
    return row


def learning_curve(
    args,
    run_dir: Path,
    chains: int,
    task_episodes: int,
    train_minutes: float | None = None,
    steps: list[int] | None = None,
) -> list[dict]:
    """Evaluate the run's checkpoints (those at `steps`, default all) on the first `chains` chains
    and, if task_episodes > 0, on the task suite `args.suite`."""
    found = checkpoints(run_dir)
    last_step = found[-1][0]
    curve = []
    for step, checkpoint in found:
        if steps is not None and step not in steps:
            continue
        chains_info = evaluate(args, checkpoint, "long_horizon", chains, run_dir / f"eval_chains_{step}")
        tasks_info = None
        if task_episodes > 0:
            tasks_info = evaluate(args, checkpoint, args.suite, task_episodes, run_dir / f"eval_tasks_{step}")
        minutes = None if train_minutes is None else train_minutes * step / last_step
        curve.append(curve_point(step, chains_info, tasks_info, minutes, args.eval_seed))
        print(format_point(curve[-1]), flush=True)
    return curve


def format_point(row: dict) -> str:
    text = (
        f"step {row['step']:>7}: average length {row['avg_len']:.2f}, SR(1) {row['sr1']:6.1%} ({row['chains']} chains)"
    )
    if "task_mean" in row:
        text += f", single tasks {row['task_mean']:.1%} ({row['task_episodes']} per task)"
    return text


def plot_curve(curve: list[dict], path: Path) -> None:
    """Average length and single-task success against training minutes (or steps)."""
    use_minutes = all(row.get("minutes") is not None for row in curve)
    x = [row["minutes"] if use_minutes else row["step"] for row in curve]
    xlabel = "training minutes" if use_minutes else "training step"
    has_tasks = all("task_mean" in row for row in curve)
    fig, axes = plt.subplots(1, 2 if has_tasks else 1, figsize=(9 if has_tasks else 4.5, 3.5), squeeze=False)
    chains = sorted({row["chains"] for row in curve})
    left = axes[0, 0]
    left.plot(x, [row["avg_len"] for row in curve], marker="o")
    left.set(
        xlabel=xlabel,
        ylabel="average length",
        ylim=(0, max(1.0, 1.2 * max(row["avg_len"] for row in curve))),
        title=f"CALVIN chains ({' / '.join(map(str, chains))} per point)",
    )
    if has_tasks:
        episodes = sorted({row["task_episodes"] for row in curve})
        right = axes[0, 1]
        right.plot(x, [100 * row["task_mean"] for row in curve], marker="o")
        right.set(
            xlabel=xlabel,
            ylabel="mean success %",
            ylim=(0, 100),
            title=f"single tasks ({' / '.join(map(str, episodes))} episodes per task)",
        )
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run", type=Path, help="a lerobot-train output_dir")
    parser.add_argument("--chains", type=int, default=50, help="first N of CALVIN's 1000 chains (from --eval-seed)")
    parser.add_argument("--task-episodes", type=int, default=0, help="episodes per task of the suite; 0: chains only")
    parser.add_argument("--suite", default="all_tasks", help="all_tasks (the 34) or a comma-separated list of tasks")
    parser.add_argument("--train-minutes", type=float, help="the run's training time: the plot's x axis")
    parser.add_argument("--scene", default="D")
    parser.add_argument("--cameras", action="store_true", help="the policy reads both cameras")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--eval-batch-size", type=int, default=2, help="parallel envs in lerobot-eval")
    parser.add_argument("--eval-seed", type=int, default=DEFAULT_SEED, help="1500: validation chains 500-599")
    args = parser.parse_args(argv)
    curve = learning_curve(args, args.run, args.chains, args.task_episodes, args.train_minutes)
    (args.run / "learning_curve.json").write_text(json.dumps(curve, indent=1) + "\n")
    plot_curve(curve, args.run / "learning_curve.png")
    print(f"curve: {args.run / 'learning_curve.json'}, plot: {args.run / 'learning_curve.png'}")


if __name__ == "__main__":
    main()
