"""The main job: play data in scene D -> `lerobot-train` MDT -> `lerobot-eval` on CALVIN -> CALVIN's table.

    .venv/bin/python scripts/main.py                      # the CPU default (state observations)
    .venv/bin/python scripts/main.py --preset paper_d --cameras --device cuda --frames 500000 \\
        --steps 20000 --batch-size 128 --chains 1000      # paper scale on a GPU machine

Steps (each skipped when its output exists, so an interrupted run continues):
1. generate a play dataset with the scripted agent (`scripts/generate_play_data.py`);
2. train with the unchanged `lerobot-train --policy.type=mdt --env.type=calvin`;
3. evaluate the first N of CALVIN's 1000 chains and every one of the 34 tasks with `lerobot-eval`;
4. print CALVIN's table (SR(1)..SR(5), average length) and per-task success, write results.md and a PNG.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))

from generate_play_data import generate  # noqa: E402

from gym_calvin.results import calvin_table, format_table, format_task_table, plot_table, task_suite_table  # noqa: E402

BIN = Path(sys.executable).parent


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--output-dir", type=Path, default=Path("outputs/main"))
    parser.add_argument("--scene", default="D")
    parser.add_argument("--frames", type=int, default=150_000, help="play-data frames to generate")
    parser.add_argument("--cameras", action="store_true", help="record and train on both cameras")
    parser.add_argument("--preset", default="cpu", help="MDT preset (cpu: state observations)")
    parser.add_argument("--steps", type=int, default=10_000, help="lerobot-train steps")
    parser.add_argument("--batch-size", type=int, default=64)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--chains", type=int, default=100, help="first N of CALVIN's 1000 chains")
    parser.add_argument("--task-episodes", type=int, default=2, help="episodes per task in the single-task suite")
    parser.add_argument(
        "--suite", default="all_tasks", help="single-task suite: all_tasks (the 34) or a comma-separated list of tasks"
    )
    parser.add_argument("--eval-batch-size", type=int, default=2, help="parallel envs in lerobot-eval")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--workers", type=int, default=1, help="lerobot-train data-loading workers")
    parser.add_argument("--data-workers", type=int, default=os.cpu_count() or 1, help="processes generating play data")
    # On 2 cores one torch thread beside one loader process is several times faster than two
    # threads competing with the loader (measured: 0.15 s against 1.5-9 s per step).
    parser.add_argument("--torch-threads", type=int, default=1, help="OMP_NUM_THREADS for training; 0: torch's default")
    return parser.parse_args(argv)


def run(command: list[str], log: Path, threads: int | None = None) -> None:
    """Run a command with its output in a log file; fail loudly with the log's tail."""
    print("$", " ".join(command), flush=True)
    env = dict(os.environ, OMP_NUM_THREADS=str(threads)) if threads else None
    with log.open("w") as f:
        process = subprocess.run(command, stdout=f, stderr=subprocess.STDOUT, env=env)
    if process.returncode != 0:
        raise SystemExit(f"command failed ({process.returncode}); see {log}:\n{log.read_text()[-3000:]}")


def evaluate(args, checkpoint: Path, task: str, n_episodes: int, out: Path, goal_type: str = "language") -> dict:
    """lerobot-eval with its default seed (1000), so episode i of the chains runs CALVIN's chain i."""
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
                f"--eval.batch_size={args.eval_batch_size}",
                f"--output_dir={out}",
            ],
            out.parent / f"{out.name}.log",
        )
    return json.loads((out / "eval_info.json").read_text())


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    out = args.output_dir
    out.mkdir(parents=True, exist_ok=True)
    dataset = out / f"play_{args.scene}_{args.frames}{'_cameras' if args.cameras else ''}"
    train_dir = out / f"train_{args.preset}_{args.steps}"
    checkpoint = train_dir / "checkpoints" / "last" / "pretrained_model"
    timings = {}

    start = time.time()
    if not dataset.exists():
        generate(
            dataset, f"local/{dataset.name}", scene=args.scene, num_frames=args.frames, cameras=args.cameras,
            seed=args.seed, workers=args.data_workers,
        )
    timings["generate_s"] = time.time() - start

    start = time.time()
    if not checkpoint.exists():
        run(
            [
                str(BIN / "lerobot-train"),
                "--policy.type=mdt",
                f"--policy.preset={args.preset}",
                f"--policy.device={args.device}",
                "--env.type=calvin",
                f"--env.obs_type={'pixels_agent_pos' if args.cameras else 'state'}",
                f"--env_eval_freq={args.steps + 1}",
                f"--dataset.repo_id=local/{dataset.name}",
                f"--dataset.root={dataset.absolute()}",
                f"--steps={args.steps}",
                f"--batch_size={args.batch_size}",
                f"--save_freq={min(args.steps, 2000)}",
                f"--log_freq={max(1, min(200, args.steps // 20))}",
                f"--num_workers={args.workers}",
                f"--seed={args.seed}",
                f"--output_dir={train_dir.absolute()}",
                "--wandb.enable=false",
            ],
            out / f"{train_dir.name}.log",
            threads=args.torch_threads,
        )
    timings["train_s"] = time.time() - start

    start = time.time()
    chains = calvin_table(evaluate(args, checkpoint, "long_horizon", args.chains, out / "eval_chains"))
    tasks = task_suite_table(evaluate(args, checkpoint, args.suite, args.task_episodes, out / "eval_tasks"))
    sections = [
        "## Long-horizon chains\n\n" + format_table(chains),
        "## Single tasks, language goals\n\n" + format_task_table(tasks),
    ]
    if args.cameras:  # goal images need a camera policy
        image_tasks = task_suite_table(
            evaluate(args, checkpoint, args.suite, args.task_episodes, out / "eval_tasks_image", goal_type="image")
        )
        sections.append("## Single tasks, image goals\n\n" + format_task_table(image_tasks))
    timings["eval_s"] = time.time() - start

    report = "\n\n".join(
        [
            f"# MDT ({args.preset}) on CALVIN {args.scene}->{args.scene}",
            f"dataset: {dataset} ({args.frames} frames), {args.steps} steps x batch {args.batch_size}",
            *sections,
            "timings (s): " + json.dumps({k: round(v) for k, v in timings.items()}),
        ]
    )
    (out / "results.md").write_text(report + "\n")
    plot_table(chains, out / "calvin_table.png")
    print(report)
    print(f"\nresults: {out / 'results.md'}, plot: {out / 'calvin_table.png'}, videos: {out}/eval_*/videos")


if __name__ == "__main__":
    main()
