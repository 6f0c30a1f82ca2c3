"""MDT's goal switches side by side: every row trained on the same play data for about the same
training time and evaluated alike (first 100 chains, 5 episodes of each task), one table and plot.

    .venv/bin/python scripts/ablations.py --output-dir outputs/ablations            # all rows
    .venv/bin/python scripts/ablations.py --rows language_only both --eval-seed 1500  # some, on validation chains

Each row is the main job (`scripts/main.py`) in <output-dir>/<row>/ on one dataset generated once in
<output-dir>/, so a finished row is skipped and an interrupted one continues where it stopped. Rows
train for the same time, not the same steps: a step with both goal passes costs about twice one with
language goals only (RESULTS.md, "Goal modalities": 3,000 and 6,000 such steps took the same minutes side by side), so
`--steps` is the language-only rows' count (the main job's) and the other rows get as many as fit
in the same time.

The row `multi_task_dit` is LeRobot's own language-conditioned diffusion transformer, trained by the
main job's trainer (`lerobot-train` with the frames in memory) on the same dataset's labelled frames
(`gym_calvin.data.labelled`, with the scene's state in `observation.state`, the only state it reads).
Its config takes CLIP text towers only, loaded from the hub; offline it gets a randomly initialised
frozen CLIP text tower with all-MiniLM-L6-v2's tokenizer (`random_clip_text_tower`), in
<output-dir>/random_clip_text, whose absolute path the row's checkpoint keeps (move the directory and
its evaluation no longer finds it). It and the language-only MDT are also evaluated with our training
paraphrases (`--env.goal_type=train_language`) beside CALVIN's sentences; those evaluations' minutes
go to the row's timings_train_language.json, apart from the main job's own.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from gym_calvin.data.labelled import export_labelled
from gym_calvin.evaluation import evaluate, run
from gym_calvin.play.agent import LANGUAGE_WINDOWS
from gym_calvin.protocol.chains import LONG_HORIZON
from gym_calvin.protocol.results import DEFAULT_SEED, calvin_table, task_suite_table
from gym_calvin.sim.action_modes import ACTION_MODES
from lerobot_mdt.encoders import resolve_sentence_encoder

sys.path.insert(0, str(Path(__file__).resolve().parent))
import main as main_job  # noqa: E402  (scripts/ is not a package: the main job's own module)

# The default step costs, in language-only MDT steps, measured on the 2-core AMD EPYC (other machines:
# --both-passes-step-cost / --peer-step-cost). RESULTS.md, "Goal modalities": at the same training time,
# language only runs twice the steps of both goal passes, with CALVIN's windows and with the whole attempt.
BOTH_PASSES_STEP_COST = 2.0

# Row name -> (goal modalities, MDTConfig fields, training seed).
ROWS: dict[str, tuple[str, list[str], int]] = {
    "language_only": ("language_only", [], 0),  # the main job's default: the labelled windows
    "language_only_seed_1": ("language_only", [], 1),
    "both": ("both", [], 0),  # MDT's objective: the language and goal-state passes, aligned
    "both_no_alignment": ("both", ["use_goal_alignment=false"], 0),
    "both_uniform_goals": ("both", ["goal_sampling=uniform"], 0),
}
PEER_ROW = "multi_task_dit"
ALL_ROWS = (*ROWS, PEER_ROW)
# The default's two training seeds: the run-to-run noise the other rows are read against.
DEFAULT_ROWS = ("language_only", "language_only_seed_1")
# Rows evaluated with our training paraphrases as well as CALVIN's sentences.
TRAIN_LANGUAGE_ROWS = (*DEFAULT_ROWS, PEER_ROW)
# RESULTS.md, "The LeRobot peer": a multi_task_dit step as configured below costs this many language-only MDT
# steps (2.98 against 5.04 steps/s side by side, one torch thread each).
PEER_STEP_COST = 1.7
# The stand-in text tower: CLIP's text architecture at the width of MDT's cpu preset, two layers.
CLIP_STAND_IN = {
    "hidden_size": 128,
    "intermediate_size": 512,
    "num_hidden_layers": 2,
    "num_attention_heads": 4,
    "max_position_embeddings": 77,  # CLIP's context length
}


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--output-dir", type=Path, default=Path("outputs/ablations"))
    parser.add_argument("--rows", nargs="+", choices=ALL_ROWS, default=list(ALL_ROWS))
    parser.add_argument("--frames", type=int, default=150_000, help="play-data frames (seed 0), shared by all rows")
    parser.add_argument("--steps", type=int, default=15_000, help="steps of the language-only rows")
    parser.add_argument("--chains", type=int, default=100)
    parser.add_argument("--task-episodes", type=int, default=5)
    parser.add_argument("--eval-seed", type=int, default=DEFAULT_SEED, help="1500: validation chains 500-599")
    parser.add_argument("--action-mode", choices=tuple(ACTION_MODES), default="relative")
    parser.add_argument("--language-windows", choices=LANGUAGE_WINDOWS, default="attempt")
    parser.add_argument(
        "--both-passes-step-cost",
        type=float,
        default=BOTH_PASSES_STEP_COST,
        help="a both-goal-pass step in language-only steps: those rows train --steps / this (measured here: 2.0)",
    )
    parser.add_argument(
        "--peer-step-cost",
        type=float,
        default=PEER_STEP_COST,
        help="a multi_task_dit step in language-only MDT steps: the peer trains --steps / this (measured here: 1.7)",
    )
    args = parser.parse_args(argv)
    for name in ("both_passes_step_cost", "peer_step_cost"):
        if getattr(args, name) <= 0:
            parser.error(f"--{name.replace('_', '-')} must be positive")
    return args


def row_argv(args: argparse.Namespace, row: str, dataset: Path) -> list[str]:
    """The main job's arguments for one row."""
    goals, fields, seed = ROWS[row]
    steps = args.steps if goals == "language_only" else round(args.steps / args.both_passes_step_cost)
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


def peer_job(args: argparse.Namespace, labelled: Path) -> argparse.Namespace:
    """The multi_task_dit row as a main job's settings (paths, steps, evaluation); its training
    directory carries the policy's name where an MDT job's carries the preset's."""
    job = main_job.parse_args(
        [
            f"--output-dir={args.output_dir / PEER_ROW}",
            f"--dataset={labelled}",
            f"--steps={round(args.steps / args.peer_step_cost)}",
            "--seed=0",
            f"--chains={args.chains}",
            f"--task-episodes={args.task_episodes}",
            f"--eval-seed={args.eval_seed}",
            f"--action-mode={args.action_mode}",
            "--curve-checkpoints=0",
        ]
    )
    job.preset = PEER_ROW
    return job


def peer_policy_args(device: str, text_tower: Path) -> list[str]:
    """multi_task_dit's --policy.* arguments, sized and scheduled like MDT's cpu preset."""
    return [
        f"--policy.type={PEER_ROW}",
        f"--policy.device={device}",
        "--policy.push_to_hub=false",
        f"--policy.text_encoder_name={text_tower}",
        "--policy.tokenizer_max_length=32",  # our instructions are at most 20 tokens
        # MDT's chunk: one observation, 10 actions, all executed (docs/mdt.md).
        "--policy.n_obs_steps=1",
        "--policy.horizon=10",
        "--policy.n_action_steps=10",
        # The width, depth (2 encoder + 3 decoder layers), heads, dropout and rate of MDT's cpu preset.
        "--policy.hidden_dim=128",
        "--policy.num_layers=5",
        "--policy.num_heads=4",
        "--policy.dropout=0.0",
        "--policy.optimizer_lr=1e-3",
        # Chunks padded past an episode's end (the last action repeated) count in no loss, as in MDT.
        "--policy.do_mask_loss_for_padding=true",
        # MDT samples a chunk in 10 DDIM steps; multi_task_dit's default is 100 DDPM steps.
        "--policy.noise_scheduler_type=DDIM",
        "--policy.num_inference_steps=10",
    ]


def random_clip_text_tower(path: Path, seed: int = 0) -> None:
    """A randomly initialised CLIP text model (`CLIP_STAND_IN`) with all-MiniLM-L6-v2's WordPiece
    tokenizer, saved at `path` (a name with "clip" in it, which multi_task_dit requires), all or
    nothing. The tower pools at the tokenizer's [SEP], the end of every instruction."""
    import torch
    from transformers import AutoTokenizer, CLIPTextConfig, CLIPTextModel

    if "clip" not in path.name.lower():
        raise ValueError(f"multi_task_dit takes CLIP towers only: {path.name!r} must contain 'clip'")
    tokenizer = AutoTokenizer.from_pretrained(resolve_sentence_encoder(None))
    config = CLIPTextConfig(
        vocab_size=tokenizer.vocab_size,
        bos_token_id=tokenizer.cls_token_id,
        eos_token_id=tokenizer.sep_token_id,
        pad_token_id=tokenizer.pad_token_id,
        **CLIP_STAND_IN,
    )
    torch.manual_seed(seed)
    staging = path.with_name(f".{path.name}.partial")
    CLIPTextModel(config).save_pretrained(staging)
    tokenizer.save_pretrained(staging)
    staging.rename(path)


def labelled_dataset(args: argparse.Namespace, dataset: Path) -> Path:
    """Where the row multi_task_dit's training data, the labelled frames of `dataset`, goes."""
    return args.output_dir / f"labelled_{dataset.name}_joined_state"


def run_peer_row(args: argparse.Namespace, dataset: Path) -> None:
    """Export the labelled frames, build the text tower, train multi_task_dit and evaluate it, each
    step skipped when its output exists."""
    labelled = labelled_dataset(args, dataset)
    if not labelled.exists():
        export_labelled(dataset, labelled, f"local/{labelled.name}", joined_state=True)
    text_tower = args.output_dir / "random_clip_text"
    if not text_tower.exists():
        random_clip_text_tower(text_tower)
    job = peer_job(args, labelled)
    paths = main_job.JobPaths.of(job)
    job.output_dir.mkdir(parents=True, exist_ok=True)
    path = timings_file(job, "language")
    with main_job.stage(main_job.read_timings(path), path, "training"):
        if not paths.checkpoint.exists():
            policy = peer_policy_args(job.device, text_tower.absolute())
            command, threads = main_job.train_command(
                job, labelled, paths.train_dir, job.steps, policy_args=policy, env_args=["--env.joined_state=true"]
            )
            run(command, job.output_dir / f"{paths.train_dir.name}.log", threads=threads)
    evaluate_row(job, goal_types=("language", "train_language"))


def timings_file(job: argparse.Namespace, goal_type: str) -> Path:
    """The job's own timings.json, or another file for evaluations with another goal type."""
    return job.output_dir / ("timings.json" if goal_type == "language" else f"timings_{goal_type}.json")


def evaluate_row(job: argparse.Namespace, goal_types: tuple[str, ...]) -> None:
    """A row's chains and single tasks with each goal type, as the main job evaluates them."""
    paths = main_job.JobPaths.of(job)
    settings = main_job.eval_settings(job)
    for goal_type in goal_types:
        chains, tasks = eval_dirs(paths, goal_type)
        path = timings_file(job, goal_type)
        timings = main_job.read_timings(path)
        with main_job.stage(timings, path, f"evaluation: {job.chains} chains"):
            evaluate(settings, paths.checkpoint, LONG_HORIZON, job.chains, chains, goal_type)
        with main_job.stage(timings, path, f"evaluation: single tasks x {job.task_episodes}"):
            evaluate(settings, paths.checkpoint, job.suite, job.task_episodes, tasks, goal_type)


def eval_dirs(paths, goal_type: str) -> tuple[Path, Path]:
    """(chains, single tasks) evaluation directories of a job with `goal_type`: the main job's own
    for CALVIN's sentences, with the goal type appended otherwise."""
    if goal_type == "language":
        return paths.chains, paths.tasks
    return paths.chains.with_name(f"{paths.chains.name}_{goal_type}"), paths.tasks.with_name(
        f"{paths.tasks.name}_{goal_type}"
    )


def row_result(job: argparse.Namespace) -> dict | None:
    """A row's numbers from its evaluations and timings; None while it is unfinished. With our
    training paraphrases where those evaluations exist (`train_language`)."""
    paths = main_job.JobPaths.of(job)
    result = None
    for goal_type in ("language", "train_language"):
        chains_path, tasks_path = (path / "eval_info.json" for path in eval_dirs(paths, goal_type))
        if not (chains_path.exists() and tasks_path.exists()):
            break
        chains = calvin_table(json.loads(chains_path.read_text()), seed=job.eval_seed)
        tasks = task_suite_table(json.loads(tasks_path.read_text()))
        numbers = {
            "success_rates": chains["success_rates"],
            "avg_len": chains["avg_len"],
            "task_success": tasks["mean_rate"],
        }
        if result is None:
            timings = main_job.read_timings(timings_file(job, "language"))
            result = {"steps": job.steps, "training_minutes": timings["training"] / 60, **numbers}
        else:
            result[goal_type] = numbers
    return result


def format_rows(results: dict[str, dict]) -> str:
    """The table: CALVIN's sentences, then our training paraphrases where a row was evaluated with them."""
    lines = [
        "| row | steps | training minutes | SR 1 / 2 / 3 / 4 / 5 | average length | single tasks "
        "| average length, training paraphrases | single tasks, training paraphrases |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for row, r in results.items():
        rates = " / ".join(f"{100 * rate:.0f}%" for rate in r["success_rates"])
        paraphrases = r.get("train_language")
        extra = f"{paraphrases['avg_len']:.2f} | {100 * paraphrases['task_success']:.1f}%" if paraphrases else "- | -"
        lines.append(
            f"| {row} | {r['steps']:,} | {r['training_minutes']:.1f} | {rates} | {r['avg_len']:.2f} "
            f"| {100 * r['task_success']:.1f}% | {extra} |"
        )
    return "\n".join(lines)


def plot_rows(results: dict[str, dict], path: Path) -> None:
    """Average length and single-task success per row, with CALVIN's sentences and (where a row was
    evaluated with them) our training paraphrases; the span between the default's two seeds shaded
    as the run-to-run noise."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    rows = list(results)
    y = np.arange(len(rows))
    fig, axes = plt.subplots(1, 2, figsize=(11, 0.7 * len(rows) + 2.2), sharey=True, layout="constrained")
    for ax, key, scale, label in zip(
        axes,
        ("avg_len", "task_success"),
        (1, 100),
        ("average length (chains)", "single-task success (%)"),
        strict=True,
    ):
        seeds = [results[r][key] * scale for r in DEFAULT_ROWS if r in results]
        if len(seeds) == 2:
            ax.axvspan(min(seeds), max(seeds), color="0.85", label="the default's two seeds")
        ax.barh(y - 0.2, [results[r][key] * scale for r in rows], height=0.4, label="CALVIN's sentences")
        paraphrased = [r for r in rows if "train_language" in results[r]]
        ax.barh(
            [y[rows.index(r)] + 0.2 for r in paraphrased],
            [results[r]["train_language"][key] * scale for r in paraphrased],
            height=0.4,
            hatch="//",
            label="our training paraphrases",
        )
        ax.set_xlabel(label)
    axes[0].set_yticks(y, rows)
    axes[0].invert_yaxis()
    fig.legend(*axes[0].get_legend_handles_labels(), loc="outside lower center", ncol=3, fontsize=8)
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
        if row == PEER_ROW:
            print(f"== {row}: LeRobot's multi_task_dit on the labelled frames", flush=True)
            run_peer_row(args, dataset)
            continue
        argv_row = row_argv(args, row, dataset)
        print(f"== {row}: scripts/main.py {' '.join(argv_row)}", flush=True)
        main_job.main(argv_row)
        if row in TRAIN_LANGUAGE_ROWS:
            evaluate_row(main_job.parse_args(argv_row), goal_types=("train_language",))
    # Every finished row, also those of earlier calls with other --rows.
    jobs = {row: main_job.parse_args(row_argv(args, row, dataset)) for row in ROWS}
    if labelled_dataset(args, dataset).exists():
        jobs[PEER_ROW] = peer_job(args, labelled_dataset(args, dataset))
    results = {row: row_result(job) for row, job in jobs.items()}
    results = {row: result for row, result in results.items() if result is not None}
    table = format_rows(results)
    (args.output_dir / "ablations.md").write_text(table + "\n")
    plot_rows(results, args.output_dir / "ablations.png")
    print(table)
    print(f"\ntable: {args.output_dir / 'ablations.md'}, plot: {args.output_dir / 'ablations.png'}")


if __name__ == "__main__":
    main()
