"""The main job: play data in scene D -> `lerobot-train` MDT -> `lerobot-eval` on CALVIN -> CALVIN's table.

    .venv/bin/python scripts/main.py                      # the CPU default (state observations)
    .venv/bin/python scripts/main.py --preset paper_d --cameras --device cuda --frames 500000 \\
        --steps 20000 --batch-size 128 --chains 1000      # paper scale on a GPU machine

In Python: `run_job(MainJob(steps=3000, chains=10))`; other jobs (`mdt_jobs.ablations`) derive theirs
with `dataclasses.replace`.

Steps (each skipped when it finished with the same settings, so an interrupted run continues; a
resume with other settings stops and names them: `mdt_jobs.stage_settings`):
1. generate a play dataset with the scripted agent (`gym_calvin.play.generate`);
2. train with `python -m lerobot_mdt.train --policy.type=mdt --env.type=calvin` (`lerobot-train` with
   MDT's labelled-frame sampler, state-only frames held in memory), or the plain `lerobot-train` (`--loader`);
3. evaluate the first N of CALVIN's 1000 chains and every one of the 34 tasks with `lerobot-eval`;
4. evaluate intermediate checkpoints more briefly for a learning curve (`--curve-checkpoints`);
5. print CALVIN's table (SR(1)..SR(5), average length), per-task success and where each minute went,
   write results.md, the table's PNG and the learning curve's PNG.
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys
import time
from contextlib import contextmanager
from pathlib import Path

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
from gym_calvin.sim.calvin_checkout import resolve_checkout_path, use_checkout_for_this_job
from lerobot_mdt.configuration_mdt import ATTENTION_BACKENDS, GOAL_MODALITIES, MDTConfig
from mdt_jobs.cli import option, parse
from mdt_jobs.evaluation import (
    BIN,
    EvalSettings,
    curve_point,
    evaluate,
    format_curve,
    learning_curve,
    plot_curve,
    run,
)
from mdt_jobs.skills import format_skills, skill_rows, windows_per_task
from mdt_jobs.stage_settings import command_settings, input_settings, run_once

# MDTConfig fields the job's training command sets from its own flags.
JOB_POLICY_FIELDS = ("preset", "device", "binary_gripper", "goal_modalities", "attention_backend")
# MainJob fields the play data depend on (not --data-workers: the data are the same for any).
PLAY_DATA_FIELDS = ("scene", "frames", "seed", "cameras", "action_mode", "language_windows")


@dataclasses.dataclass(frozen=True)
class MainJob:
    """The main job's settings (its command line: `--field-name`, e.g. `--output-dir`)."""

    output_dir: Path = option(Path("outputs/main"))
    scene: str = option("D")
    frames: int = option(150_000, "play-data frames to generate")
    cameras: bool = option(False, "record and train on both cameras")
    preset: str = option("cpu", "MDT preset (cpu: state observations)")
    action_mode: str = option(
        "relative",
        "what the policy learns and the env executes: CALVIN's relative actions, or the absolute tool pose "
        "with Euler angles or with a rotation vector (RESULTS.md, Action modes)",
        choices=tuple(ACTION_MODES),
    )
    goal_modalities: str = option(
        "language_only",
        "goals the policy trains on: both (MDT's language and goal-state passes), language_only (the "
        "labelled windows, a cheaper step; RESULTS.md, Goal modalities, compares them at the same "
        "training time)",
        choices=GOAL_MODALITIES,
    )
    language_windows: str = option(
        "attempt",
        "what a completed task's language window covers in the generated play data: CALVIN's last 64 "
        "frames, or the agent's whole attempt (RESULTS.md, Language windows)",
        choices=LANGUAGE_WINDOWS,
    )
    policy_arg: tuple[str, ...] = option(
        (),
        "an MDTConfig field for training, passed as --policy.FIELD=VALUE (repeatable; e.g. goal_sampling=uniform)",
        repeat=True,
        metavar="FIELD=VALUE",
    )
    dataset: Path | None = option(
        None,
        "train on this existing LeRobotDataset instead of generating play data (--frames and "
        "--language-windows are then unused)",
        value_type=Path,
    )
    steps: int = option(15_000, "lerobot-train steps")
    attention_backend: str | None = option(
        None,
        "PyTorch's attention kernel (MDTConfig.attention_backend); unset: math on the CPU, where it is faster "
        "for MDT's few tokens (BENCHMARKS.md, Training throughput), else auto",
        choices=ATTENTION_BACKENDS,
        value_type=str,
    )
    batch_size: int = option(128)
    device: str = option("cpu")
    chains: int = option(100, "first N of CALVIN's 1000 chains")
    task_episodes: int = option(5, "episodes per task in the single-task suite")
    suite: str = option("all_tasks", "single-task suite: all_tasks (the 34) or a comma-separated list of tasks")
    eval_batch_size: int = option(2, "parallel envs in lerobot-eval")
    video_size: int = option(EvalSettings.video_size, "pixels of the evaluation videos' frames")
    eval_seed: int = option(DEFAULT_SEED, "chain i runs (seed + i) % 1000; 1500: validation chains 500-599")
    curve_checkpoints: int = option(2, "intermediate checkpoints on the learning curve")
    curve_chains: int = option(50, "chains per intermediate checkpoint")
    curve_task_episodes: int = option(1, "episodes per task per intermediate checkpoint")
    seed: int = option(0)
    calvin_env: str | None = option(
        None,
        "a calvin_env checkout: generate play data and evaluate in CALVIN's own scene (README)",
        value_type=str,
    )
    loader: str = option(
        "auto",
        "in_memory: lerobot_mdt.train with state-only data held in memory in the training process, two torch "
        "threads and no loader process; lerobot: the plain lerobot-train, which samples unlabelled frames too "
        "(so --goal-modalities both only), its own reader with one loader process beside one torch thread; "
        "auto: in_memory without cameras, else lerobot_mdt.train with LeRobot's reader",
        choices=("auto", "in_memory", "lerobot"),
    )
    data_workers: int = option(os.cpu_count() or 1, "processes generating play data")

    def __post_init__(self):
        fields = {f.name for f in dataclasses.fields(MDTConfig)}
        for item in self.policy_arg:
            field, sep, value = item.partition("=")
            if not sep or not value or field not in fields:
                raise ValueError(
                    f"--policy-arg takes FIELD=VALUE, FIELD an MDTConfig field (goal_sampling=uniform), got {item!r}"
                )
            if field in JOB_POLICY_FIELDS:
                raise ValueError(f"--policy-arg {item!r}: the job sets {field} itself; use its own flag")
        if self.loader == "lerobot" and self.goal_modalities == "language_only":
            raise ValueError(
                "--loader lerobot runs the plain lerobot-train, whose batches hold unlabelled frames, which "
                "--goal-modalities language_only refuses: use --loader auto or in_memory (lerobot_mdt.train "
                "samples the labelled frames), or --goal-modalities both"
            )
        if self.dataset is not None and not (self.dataset / "meta" / "info.json").is_file():
            raise ValueError(f"--dataset {self.dataset} is not a LeRobotDataset (no meta/info.json)")

    @property
    def attention_kernel(self) -> str:
        """--attention-backend, or the kernel for the job's device where it is unset."""
        if self.attention_backend is not None:
            return self.attention_backend
        return "math" if self.device == "cpu" else "auto"


def parse_args(argv: list[str] | None = None) -> MainJob:
    return parse(MainJob, argv, __doc__)


@dataclasses.dataclass(frozen=True)
class JobPaths:
    """Where a job's stages write. The training directory's name carries the main settings that change
    the policy and the evaluations live inside it, named by what they ran, so that runs of those
    settings sit side by side; each stage's settings file (`stage_settings`) catches the others."""

    dataset: Path
    train_dir: Path
    chains: Path
    tasks: Path
    tasks_image: Path

    @classmethod
    def of(cls, job: MainJob) -> JobPaths:
        out = job.output_dir
        cameras = "_cameras" if job.cameras else ""
        scene = f"{job.scene}_calvin_scene" if job.calvin_env else job.scene
        generated = out / f"play_{scene}_{job.frames}{cameras}_{job.action_mode}_{job.language_windows}_windows"
        overrides = "".join(f"_{item.replace('=', '-').replace('/', '-')}" for item in sorted(job.policy_arg))
        # Another kernel gives other floats, so another checkpoint; "auto" (PyTorch's choice) adds nothing.
        kernel = "" if job.attention_kernel == "auto" else f"_{job.attention_kernel}_attention"
        data = f"_{job.language_windows}_windows" if job.dataset is None else f"_on_{job.dataset.name}"
        train_dir = (
            out / f"train_{job.preset}_{job.steps}_{job.action_mode}_{job.goal_modalities}{data}{kernel}{overrides}"
        )
        suite = job.suite.replace(",", "+")
        tasks = f"eval_tasks_{suite}_{job.task_episodes}x_seed_{job.eval_seed}"
        return cls(
            dataset=generated if job.dataset is None else job.dataset,
            train_dir=train_dir,
            chains=train_dir / f"eval_chains_{job.chains}_seed_{job.eval_seed}",
            tasks=train_dir / tasks,
            tasks_image=train_dir / f"{tasks}_image_goals",
        )

    @property
    def checkpoint(self) -> Path:
        """The training's last checkpoint, what the evaluations run."""
        return self.train_dir / "checkpoints" / "last" / "pretrained_model"


def play_data_settings(job: MainJob) -> dict:
    """What the job's play data depend on: `PLAY_DATA_FIELDS` and the calvin_env checkout."""
    checkout = resolve_checkout_path(job.calvin_env)
    settings = {name: getattr(job, name) for name in PLAY_DATA_FIELDS}
    return {**settings, "calvin_env": None if checkout is None else str(checkout)}


def play_data_stage(job: MainJob, dataset: Path) -> None:
    """The job's play data at `dataset`, generated unless a finished run with the same settings made them."""
    run_once(dataset, play_data_settings(job), lambda: generate_play_data(job, dataset))


def generate_play_data(job: MainJob, dataset: Path) -> None:
    """The job's play data: --frames frames of scene --scene with the data seed, at `dataset`."""
    generate(
        dataset,
        f"local/{dataset.name}",
        scene=job.scene,
        num_frames=job.frames,
        cameras=job.cameras,
        action_mode=job.action_mode,
        language_windows=job.language_windows,
        seed=job.seed,
        workers=job.data_workers,
    )


def mdt_policy_args(job: MainJob) -> list[str]:
    """The job's --policy.* arguments: MDT with the job's preset, goals and --policy-arg fields."""
    return [
        "--policy.type=mdt",
        f"--policy.preset={job.preset}",
        f"--policy.device={job.device}",
        "--policy.binary_gripper=true",  # CALVIN's gripper action is exactly +-1
        f"--policy.goal_modalities={job.goal_modalities}",
        f"--policy.attention_backend={job.attention_kernel}",
        *(f"--policy.{item}" for item in job.policy_arg),
    ]


def train_command(
    job: MainJob,
    dataset: Path,
    train_dir: Path,
    save_freq: int,
    policy_args: list[str] | None = None,
    env_args=(),
) -> tuple[list[str], int]:
    """The training command and its torch threads, for MDT (`mdt_policy_args`) unless `policy_args`
    names another policy; `env_args` are further --env.* settings. On 2 cores LeRobot's reader
    needs a loader process of its own, and a second torch thread beside it only competes; with the
    data in memory every core trains (RESULTS.md, "Data scale and training budget"), or
    OMP_NUM_THREADS threads where the caller set it."""
    in_memory = job.loader == "in_memory" or (job.loader == "auto" and not job.cameras)
    if in_memory and job.cameras:
        raise SystemExit("--loader=in_memory holds state-only data; with --cameras use --loader=auto")
    entry = [str(BIN / "lerobot-train")] if job.loader == "lerobot" else [sys.executable, "-m", "lerobot_mdt.train"]
    command = [
        *entry,
        *(mdt_policy_args(job) if policy_args is None else policy_args),
        "--env.type=calvin",
        f"--env.obs_type={'pixels_agent_pos' if job.cameras else 'state'}",
        f"--env.action_mode={job.action_mode}",
        *env_args,
        f"--env_eval_freq={job.steps + 1}",
        f"--dataset.repo_id=local/{dataset.name}",
        f"--dataset.root={dataset.absolute()}",
        f"--steps={job.steps}",
        f"--batch_size={job.batch_size}",
        f"--save_freq={save_freq}",
        f"--log_freq={max(1, min(200, job.steps // 20))}",
        f"--num_workers={0 if in_memory else 1}",
        f"--seed={job.seed}",
        f"--output_dir={train_dir.absolute()}",
        "--trackio.enable=false",
    ]
    threads = int(os.environ.get("OMP_NUM_THREADS", os.cpu_count() or 1)) if in_memory else 1
    return command, threads


def train(job: MainJob, dataset: Path, train_dir: Path, save_freq: int, **command_args) -> None:
    """`train_command` (with `command_args`: policy_args, env_args) into `train_dir`, unless a finished run
    with the same settings trained there: the trainer, the dataset's settings and every training flag
    that changes the checkpoints."""
    command, threads = train_command(job, dataset, train_dir, save_freq, **command_args)
    settings = {
        "trainer": "lerobot-train" if job.loader == "lerobot" else "lerobot_mdt.train",
        "dataset": input_settings(dataset),
        **command_settings(command),
    }
    log = train_dir.with_name(f"{train_dir.name}.log")
    run_once(train_dir, settings, lambda: run(command, log, threads=threads))


def eval_settings(job: MainJob) -> EvalSettings:
    """How the job runs lerobot-eval."""
    return EvalSettings(
        job.scene, job.cameras, job.device, job.eval_batch_size, job.eval_seed, job.suite, job.video_size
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


def run_job(job: MainJob) -> None:
    """Every stage of the job, each skipped when it finished with the same settings."""
    if job.calvin_env:
        use_checkout_for_this_job(job.calvin_env)  # data generation and lerobot-eval's workers inherit it
    out = job.output_dir
    out.mkdir(parents=True, exist_ok=True)
    paths = JobPaths.of(job)
    dataset, train_dir = paths.dataset, paths.train_dir
    checkpoint = paths.checkpoint
    timings_path = out / "timings.json"
    timings = read_timings(timings_path)
    settings = eval_settings(job)

    with stage(timings, timings_path, "play data"):
        if job.dataset is None:
            play_data_stage(job, dataset)

    # Checkpoints at 1/(n+1), 2/(n+1), ... of the run for the learning curve, and the last one.
    save_freq = max(1, job.steps // (job.curve_checkpoints + 1))
    with stage(timings, timings_path, "training"):
        train(job, dataset, train_dir, save_freq)

    with stage(timings, timings_path, f"evaluation: {job.chains} chains"):
        chains_info = evaluate(settings, checkpoint, LONG_HORIZON, job.chains, paths.chains)
    with stage(timings, timings_path, f"evaluation: single tasks x {job.task_episodes}"):
        tasks_info = evaluate(settings, checkpoint, job.suite, job.task_episodes, paths.tasks)
    chains = calvin_table(chains_info)
    tasks = task_suite_table(tasks_info)
    sections = [
        "## Long-horizon chains\n\n" + format_table(chains),
        "## Single tasks, language goals\n\n" + format_task_table(tasks),
        "## Per skill: windows of play data, single tasks and chains\n\n"
        + format_skills(skill_rows(windows_per_task(dataset), tasks["per_task"], chains["per_task"])),
    ]
    if job.cameras:  # goal images need a camera policy
        with stage(timings, timings_path, f"evaluation: single tasks x {job.task_episodes}, image goals"):
            image_info = evaluate(settings, checkpoint, job.suite, job.task_episodes, paths.tasks_image, "image")
        sections.append("## Single tasks, image goals\n\n" + format_task_table(task_suite_table(image_info)))

    curve_plot = None
    if job.curve_checkpoints > 0:
        with stage(timings, timings_path, "learning curve"):
            steps = [save_freq * k for k in range(1, job.curve_checkpoints + 1) if save_freq * k < job.steps]
            minutes = timings["training"] / 60
            curve = learning_curve(settings, train_dir, job.curve_chains, job.curve_task_episodes, minutes, steps)
            curve.append(curve_point(job.steps, chains_info, tasks_info, minutes))
        (out / "learning_curve.json").write_text(json.dumps(curve, indent=1) + "\n")
        curve_plot = out / "learning_curve.png"
        plot_curve(curve, curve_plot)
        sections.append("## Learning curve\n\n" + format_curve(curve))

    origin = "given" if job.dataset else f"{job.frames} frames, seed {job.seed}, {job.language_windows} windows"
    report = "\n\n".join(
        [
            f"# MDT ({job.preset}) on CALVIN {job.scene}->{job.scene}",
            (
                f"dataset: {dataset} ({origin}, {job.action_mode} actions), "
                f"{job.steps} steps x batch {job.batch_size}; chains from evaluation seed {job.eval_seed}"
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


def main(argv: list[str] | None = None) -> None:
    run_job(parse_args(argv))


if __name__ == "__main__":
    main()
