"""The main job: play data in scene D -> `lerobot-train` MDT -> `lerobot-eval` on CALVIN -> CALVIN's table.

    .venv/bin/python scripts/main.py                      # the CPU default (state observations)
    .venv/bin/python scripts/main.py --preset paper_d --cameras --device cuda --frames 500000 \\
        --steps 20000 --batch-size 128 --chains 1000      # paper scale on a GPU machine

Steps (each skipped when its output exists, so an interrupted run continues):
1. generate a play dataset with the scripted agent (`gym_calvin.play.generate`);
2. train with `lerobot-train --policy.type=mdt --env.type=calvin`, for state-only data through
   `lerobot_mdt.train_in_memory` (the same trainer with the frames held in memory; `--loader`);
3. evaluate the first N of CALVIN's 1000 chains and every one of the 34 tasks with `lerobot-eval`;
4. evaluate intermediate checkpoints more briefly for a learning curve (`--curve-checkpoints`);
5. print CALVIN's table (SR(1)..SR(5), average length), per-task success and where each minute went,
   write results.md, the table's PNG and the learning curve's PNG.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
from contextlib import contextmanager
from pathlib import Path

from gym_calvin.evaluation import (
    BIN,
    EvalSettings,
    curve_point,
    evaluate,
    format_curve,
    learning_curve,
    plot_curve,
    run,
)
from gym_calvin.play.agent import LANGUAGE_WINDOWS
from gym_calvin.play.generate import generate
from gym_calvin.protocol.chains import LONG_HORIZON
from gym_calvin.protocol.results import (
    DEFAULT_SEED,
    calvin_table,
    format_table,
    format_task_table,
    plot_table,
    task_suite_table,
)
from gym_calvin.sim.action_modes import ACTION_MODES
from gym_calvin.sim.calvin_checkout import use_checkout_for_this_job
from lerobot_mdt.configuration_mdt import GOAL_MODALITIES, MDTConfig

# MDTConfig fields the job's training command sets from its own flags.
JOB_POLICY_FIELDS = ("preset", "device", "binary_gripper", "goal_modalities")


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--output-dir", type=Path, default=Path("outputs/main"))
    parser.add_argument("--scene", default="D")
    parser.add_argument("--frames", type=int, default=150_000, help="play-data frames to generate")
    parser.add_argument("--cameras", action="store_true", help="record and train on both cameras")
    parser.add_argument("--preset", default="cpu", help="MDT preset (cpu: state observations)")
    parser.add_argument(
        "--action-mode",
        choices=tuple(ACTION_MODES),
        default="relative",
        help="what the policy learns and the env executes: CALVIN's relative actions, or the absolute tool pose "
        "with Euler angles or with a rotation vector (RESULTS.md, Action modes)",
    )
    parser.add_argument(
        "--goal-modalities",
        choices=GOAL_MODALITIES,
        default="language_only",
        help="goals the policy trains on: both (MDT's language and goal-state passes), language_only (the "
        "labelled windows; a step costs about half; RESULTS.md, Goal modalities, compares them at the same "
        "training time)",
    )
    parser.add_argument(
        "--language-windows",
        choices=LANGUAGE_WINDOWS,
        default="attempt",
        help="what a completed task's language window covers in the generated play data: CALVIN's last 64 "
        "frames, or the agent's whole attempt (RESULTS.md, Language windows)",
    )
    parser.add_argument(
        "--policy-arg",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="an MDTConfig field for training, passed as --policy.FIELD=VALUE (repeatable; e.g. goal_sampling=uniform)",
    )
    parser.add_argument(
        "--dataset",
        type=Path,
        help="train on this existing LeRobotDataset instead of generating play data (--frames and "
        "--language-windows are then unused)",
    )
    parser.add_argument("--steps", type=int, default=15_000, help="lerobot-train steps")
    parser.add_argument("--batch-size", type=int, default=128)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--chains", type=int, default=100, help="first N of CALVIN's 1000 chains")
    parser.add_argument("--task-episodes", type=int, default=5, help="episodes per task in the single-task suite")
    parser.add_argument(
        "--suite", default="all_tasks", help="single-task suite: all_tasks (the 34) or a comma-separated list of tasks"
    )
    parser.add_argument("--eval-batch-size", type=int, default=2, help="parallel envs in lerobot-eval")
    parser.add_argument(
        "--video-size", type=int, default=EvalSettings.video_size, help="pixels of the evaluation videos' frames"
    )
    parser.add_argument(
        "--eval-seed",
        type=int,
        default=DEFAULT_SEED,
        help="chain i runs (seed + i) %% 1000; 1500: validation chains 500-599",
    )
    parser.add_argument(
        "--curve-checkpoints", type=int, default=2, help="intermediate checkpoints on the learning curve"
    )
    parser.add_argument("--curve-chains", type=int, default=50, help="chains per intermediate checkpoint")
    parser.add_argument(
        "--curve-task-episodes", type=int, default=1, help="episodes per task per intermediate checkpoint"
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--calvin-env",
        help="a calvin_env checkout: generate play data and evaluate in CALVIN's own scene (README)",
    )
    parser.add_argument(
        "--loader",
        choices=("auto", "in_memory", "lerobot"),
        default="auto",
        help="in_memory: state-only data held in memory in the training process (lerobot_mdt.train_in_memory), "
        "two torch threads and no loader process; lerobot: lerobot-train's own reader with one loader process "
        "beside one torch thread; auto: in_memory without cameras",
    )
    parser.add_argument("--data-workers", type=int, default=os.cpu_count() or 1, help="processes generating play data")
    args = parser.parse_args(argv)
    fields = {f.name for f in dataclasses.fields(MDTConfig)}
    for item in args.policy_arg:
        field, sep, value = item.partition("=")
        if not sep or not value or field not in fields:
            parser.error(
                f"--policy-arg takes FIELD=VALUE, FIELD an MDTConfig field (goal_sampling=uniform), got {item!r}"
            )
        if field in JOB_POLICY_FIELDS:
            parser.error(f"--policy-arg {item!r}: the job sets {field} itself; use its own flag")
    if args.dataset is not None and not (args.dataset / "meta" / "info.json").is_file():
        parser.error(f"--dataset {args.dataset} is not a LeRobotDataset (no meta/info.json)")
    return args


@dataclasses.dataclass(frozen=True)
class JobPaths:
    """Where a job's stages write. The training directory's name carries the settings that change the
    policy and the evaluations live inside it, named by what they ran, so a job resumed with other
    settings trains and evaluates anew instead of reporting an earlier run."""

    dataset: Path
    train_dir: Path
    chains: Path
    tasks: Path
    tasks_image: Path

    @classmethod
    def of(cls, args: argparse.Namespace) -> JobPaths:
        out = args.output_dir
        cameras = "_cameras" if args.cameras else ""
        scene = f"{args.scene}_calvin_scene" if args.calvin_env else args.scene
        generated = out / f"play_{scene}_{args.frames}{cameras}_{args.action_mode}_{args.language_windows}_windows"
        overrides = "".join(f"_{item.replace('=', '-').replace('/', '-')}" for item in sorted(args.policy_arg))
        data = f"_{args.language_windows}_windows" if args.dataset is None else f"_on_{args.dataset.name}"
        train_dir = out / f"train_{args.preset}_{args.steps}_{args.action_mode}_{args.goal_modalities}{data}{overrides}"
        suite = args.suite.replace(",", "+")
        tasks = f"eval_tasks_{suite}_{args.task_episodes}x_seed_{args.eval_seed}"
        return cls(
            dataset=generated if args.dataset is None else args.dataset,
            train_dir=train_dir,
            chains=train_dir / f"eval_chains_{args.chains}_seed_{args.eval_seed}",
            tasks=train_dir / tasks,
            tasks_image=train_dir / f"{tasks}_image_goals",
        )

    @property
    def checkpoint(self) -> Path:
        """The training's last checkpoint, what the evaluations run."""
        return self.train_dir / "checkpoints" / "last" / "pretrained_model"


def generate_play_data(args: argparse.Namespace, dataset: Path) -> None:
    """The job's play data: --frames frames of scene --scene with the data seed, at `dataset`."""
    generate(
        dataset,
        f"local/{dataset.name}",
        scene=args.scene,
        num_frames=args.frames,
        cameras=args.cameras,
        action_mode=args.action_mode,
        language_windows=args.language_windows,
        seed=args.seed,
        workers=args.data_workers,
    )


def mdt_policy_args(args: argparse.Namespace) -> list[str]:
    """The job's --policy.* arguments: MDT with the job's preset, goals and --policy-arg fields."""
    return [
        "--policy.type=mdt",
        f"--policy.preset={args.preset}",
        f"--policy.device={args.device}",
        "--policy.binary_gripper=true",  # CALVIN's gripper action is exactly +-1
        f"--policy.goal_modalities={args.goal_modalities}",
        *(f"--policy.{item}" for item in args.policy_arg),
    ]


def train_command(
    args, dataset: Path, train_dir: Path, save_freq: int, policy_args: list[str] | None = None, env_args=()
) -> tuple[list[str], int]:
    """The training command and its torch threads, for MDT (`mdt_policy_args`) unless `policy_args`
    names another policy; `env_args` are further --env.* settings. On 2 cores LeRobot's reader
    needs a loader process of its own, and a second torch thread beside it only competes; with the
    data in memory every core trains (RESULTS.md, "Data scale and training budget"), or
    OMP_NUM_THREADS threads where the caller set it."""
    in_memory = args.loader == "in_memory" or (args.loader == "auto" and not args.cameras)
    if in_memory and args.cameras:
        raise SystemExit("--loader=in_memory holds state-only data; with --cameras use --loader=lerobot")
    entry = [sys.executable, "-m", "lerobot_mdt.train_in_memory"] if in_memory else [str(BIN / "lerobot-train")]
    command = [
        *entry,
        *(mdt_policy_args(args) if policy_args is None else policy_args),
        "--env.type=calvin",
        f"--env.obs_type={'pixels_agent_pos' if args.cameras else 'state'}",
        f"--env.action_mode={args.action_mode}",
        *env_args,
        f"--env_eval_freq={args.steps + 1}",
        f"--dataset.repo_id=local/{dataset.name}",
        f"--dataset.root={dataset.absolute()}",
        f"--steps={args.steps}",
        f"--batch_size={args.batch_size}",
        f"--save_freq={save_freq}",
        f"--log_freq={max(1, min(200, args.steps // 20))}",
        f"--num_workers={0 if in_memory else 1}",
        f"--seed={args.seed}",
        f"--output_dir={train_dir.absolute()}",
        "--wandb.enable=false",
    ]
    threads = int(os.environ.get("OMP_NUM_THREADS", os.cpu_count() or 1)) if in_memory else 1
    return command, threads


def eval_settings(args: argparse.Namespace) -> EvalSettings:
    """How the job runs lerobot-eval."""
    return EvalSettings(
        args.scene, args.cameras, args.device, args.eval_batch_size, args.eval_seed, args.suite, args.video_size
    )


def read_timings(path: Path) -> dict:
    """The stage timings kept at `path` by earlier runs; {} before the first."""
    return json.loads(path.read_text()) if path.exists() else {}


@contextmanager
def stage(timings: dict, path: Path, name: str):
    """Time a stage of the job into the JSON file `path`. The file is kept across runs, and a stage
    that finds its output and returns at once keeps the time it took when it ran, so a resumed job
    still reports every stage."""
    start = time.time()
    yield
    elapsed = time.time() - start
    if elapsed > 1 or name not in timings:
        timings[name] = elapsed
    path.write_text(json.dumps(timings, indent=1) + "\n")


def format_timings(timings: dict) -> str:
    """Where each minute went, as a markdown table."""
    core = sum(seconds for name, seconds in timings.items() if name != "learning curve")
    lines = ["| stage | minutes |", "|---|---|"]
    lines += [f"| {name} | {seconds / 60:.1f} |" for name, seconds in timings.items()]
    lines.append(f"| data + training + evaluation | {core / 60:.1f} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    if args.calvin_env:
        use_checkout_for_this_job(args.calvin_env)  # data generation and lerobot-eval's workers inherit it
    out = args.output_dir
    out.mkdir(parents=True, exist_ok=True)
    paths = JobPaths.of(args)
    dataset, train_dir = paths.dataset, paths.train_dir
    checkpoint = paths.checkpoint
    timings_path = out / "timings.json"
    timings = read_timings(timings_path)
    settings = eval_settings(args)

    with stage(timings, timings_path, "play data"):
        if not dataset.exists():
            generate_play_data(args, dataset)

    # Checkpoints at 1/(n+1), 2/(n+1), ... of the run for the learning curve, and the last one.
    save_freq = max(1, args.steps // (args.curve_checkpoints + 1))
    with stage(timings, timings_path, "training"):
        if not checkpoint.exists():
            command, threads = train_command(args, dataset, train_dir, save_freq)
            run(command, out / f"{train_dir.name}.log", threads=threads)

    with stage(timings, timings_path, f"evaluation: {args.chains} chains"):
        chains_info = evaluate(settings, checkpoint, LONG_HORIZON, args.chains, paths.chains)
    with stage(timings, timings_path, f"evaluation: single tasks x {args.task_episodes}"):
        tasks_info = evaluate(settings, checkpoint, args.suite, args.task_episodes, paths.tasks)
    chains = calvin_table(chains_info, seed=args.eval_seed)
    tasks = task_suite_table(tasks_info)
    sections = [
        "## Long-horizon chains\n\n" + format_table(chains),
        "## Single tasks, language goals\n\n" + format_task_table(tasks),
    ]
    if args.cameras:  # goal images need a camera policy
        with stage(timings, timings_path, f"evaluation: single tasks x {args.task_episodes}, image goals"):
            image_info = evaluate(settings, checkpoint, args.suite, args.task_episodes, paths.tasks_image, "image")
        sections.append("## Single tasks, image goals\n\n" + format_task_table(task_suite_table(image_info)))

    curve_plot = None
    if args.curve_checkpoints > 0:
        with stage(timings, timings_path, "learning curve"):
            steps = [save_freq * k for k in range(1, args.curve_checkpoints + 1) if save_freq * k < args.steps]
            minutes = timings["training"] / 60
            curve = learning_curve(settings, train_dir, args.curve_chains, args.curve_task_episodes, minutes, steps)
            curve.append(curve_point(args.steps, chains_info, tasks_info, minutes, args.eval_seed))
        (out / "learning_curve.json").write_text(json.dumps(curve, indent=1) + "\n")
        curve_plot = out / "learning_curve.png"
        plot_curve(curve, curve_plot)
        sections.append("## Learning curve\n\n" + format_curve(curve))

    origin = "given" if args.dataset else f"{args.frames} frames, seed {args.seed}, {args.language_windows} windows"
    report = "\n\n".join(
        [
            f"# MDT ({args.preset}) on CALVIN {args.scene}->{args.scene}",
            (
                f"dataset: {dataset} ({origin}, {args.action_mode} actions), "
                f"{args.steps} steps x batch {args.batch_size}; chains from evaluation seed {args.eval_seed}"
            ),
            *sections,
            "## Where the minutes went\n\n" + format_timings(timings),
        ]
    )
    (out / "results.md").write_text(report + "\n")
    plot_table(chains, out / "calvin_table.png")
    print(report)
    plots = f"{out / 'calvin_table.png'}" + (f", {curve_plot}" if curve_plot else "")
    print(f"\nresults: {out / 'results.md'}, plots: {plots}, videos: {train_dir}/eval_*/videos")


if __name__ == "__main__":
    main()
