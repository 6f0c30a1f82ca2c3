"""MDT's goal switches side by side: every row trained on the same play data for about the same
training time and evaluated alike (first 100 chains, 5 episodes of each task), one table and plot.

    .venv/bin/python scripts/ablations.py --output-dir outputs/ablations            # all rows
    .venv/bin/python scripts/ablations.py --rows language_only both --eval-seed 1500  # some, on validation chains

Each row is the main job (`mdt_jobs.main_job`) with the row's settings (`ROWS`: overrides of the
main job's) in <output-dir>/<row>/ on one dataset generated once in <output-dir>/, so a finished row
is skipped and an interrupted one continues where it stopped (each stage's settings recorded beside
it, a resume with other settings an error: `mdt_jobs.stage_settings`). Rows train for the same time, not the
same steps: a step with both goal passes costs more than one with language goals only (RESULTS.md,
"Goal modalities", measures the ratio), so `--steps` is the language-only rows' count (the main job's)
and the other rows get as many as fit in the same time (`--both-passes-step-cost`).

The row `multi_task_dit` is LeRobot's own language-conditioned diffusion transformer, trained by the
main job's trainer (`lerobot_mdt.train`, the frames in memory) on the same dataset's labelled frames
(`gym_calvin.data.labelled`, with the scene's state in `observation.state`, the only state it reads).
Its config takes CLIP text towers only, loaded from the hub; offline it gets a randomly initialised
frozen CLIP text tower with all-MiniLM-L6-v2's tokenizer (`random_clip_text_tower`), in
<output-dir>/random_clip_text, whose absolute path the row's checkpoint keeps (move the directory and
its evaluation no longer finds it). It and the language-only MDT are also evaluated with our training
paraphrases (`--env.goal_type=train_language`) beside CALVIN's sentences; those evaluations' minutes
go to the row's timings_train_language.json, apart from the main job's own.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

from gym_calvin.data.labelled import export_labelled
from gym_calvin.play.agent import LANGUAGE_WINDOWS
from gym_calvin.protocol.chains import LONG_HORIZON
from gym_calvin.protocol.results import DEFAULT_SEED, calvin_table, task_suite_table
from gym_calvin.sim.action_modes import ACTION_MODES
from lerobot_mdt.encoders import resolve_sentence_encoder
from mdt_jobs import main_job
from mdt_jobs.cli import option, parse
from mdt_jobs.evaluation import evaluate
from mdt_jobs.main_job import MainJob
from mdt_jobs.stage_settings import input_settings, run_once

# The default step costs, in language-only MDT steps, as measured on the 2-core AMD EPYC of RESULTS.md,
# "Goal modalities" (other machines: --both-passes-step-cost / --peer-step-cost).
BOTH_PASSES_STEP_COST = 2.0

# Row name -> its overrides of the main job's settings.
ROWS: dict[str, dict] = {
    "language_only": {},  # the main job's default: the labelled windows
    "language_only_seed_1": {"seed": 1},
    "both": {"goal_modalities": "both"},  # MDT's objective: the language and goal-state passes, aligned
    "both_no_alignment": {"goal_modalities": "both", "policy_arg": ("use_goal_alignment=false",)},
    "both_uniform_goals": {"goal_modalities": "both", "policy_arg": ("goal_sampling=uniform",)},
}
PEER_ROW = "multi_task_dit"
ALL_ROWS = (*ROWS, PEER_ROW)
# The default's two training seeds: the run-to-run noise the other rows are read against.
DEFAULT_ROWS = ("language_only", "language_only_seed_1")
# Rows evaluated with our training paraphrases as well as CALVIN's sentences.
TRAIN_LANGUAGE_ROWS = (*DEFAULT_ROWS, PEER_ROW)
# A multi_task_dit step as configured below, in language-only MDT steps (RESULTS.md, "The LeRobot peer").
PEER_STEP_COST = 1.7
# The stand-in text tower: CLIP's text architecture at the width of MDT's cpu preset, two layers.
CLIP_STAND_IN = {
    "hidden_size": 128,
    "intermediate_size": 512,
    "num_hidden_layers": 2,
    "num_attention_heads": 4,
    "max_position_embeddings": 77,  # CLIP's context length
}
TEXT_TOWER_SEED = 0


@dataclasses.dataclass(frozen=True)
class Ablations:
    """The ablations' settings (its command line: `--field-name`)."""

    output_dir: Path = option(Path("outputs/ablations"))
    rows: tuple[str, ...] = option(ALL_ROWS, choices=ALL_ROWS)
    frames: int = option(150_000, "play-data frames (seed 0), shared by all rows")
    steps: int = option(15_000, "steps of the language-only rows")
    chains: int = option(100)
    task_episodes: int = option(5)
    eval_seed: int = option(DEFAULT_SEED, "1500: validation chains 500-599")
    action_mode: str = option("relative", choices=tuple(ACTION_MODES))
    language_windows: str = option("attempt", choices=LANGUAGE_WINDOWS)
    both_passes_step_cost: float = option(
        BOTH_PASSES_STEP_COST,
        "a both-goal-pass step in language-only steps: those rows train --steps / this (RESULTS.md, Goal modalities)",
    )
    peer_step_cost: float = option(
        PEER_STEP_COST,
        "a multi_task_dit step in language-only MDT steps: the peer trains --steps / this "
        "(RESULTS.md, The LeRobot peer)",
    )

    def __post_init__(self):
        for name in ("both_passes_step_cost", "peer_step_cost"):
            if getattr(self, name) <= 0:
                raise ValueError(f"--{name.replace('_', '-')} must be positive")

    def base_job(self, output_dir: Path, dataset: Path, steps: int) -> MainJob:
        """The main job's settings that every row shares: the dataset, the evaluation, no curve."""
        return MainJob(
            output_dir=output_dir,
            dataset=dataset,
            steps=steps,
            seed=0,
            chains=self.chains,
            task_episodes=self.task_episodes,
            eval_seed=self.eval_seed,
            action_mode=self.action_mode,
            curve_checkpoints=0,
        )


def parse_args(argv: list[str] | None = None) -> Ablations:
    return parse(Ablations, argv, __doc__)


def row_job(ablations: Ablations, row: str, dataset: Path) -> MainJob:
    """The main job of one row: the shared settings with the row's overrides, for the row's steps."""
    overrides = ROWS[row]
    both = overrides.get("goal_modalities", "language_only") != "language_only"
    steps = round(ablations.steps / ablations.both_passes_step_cost) if both else ablations.steps
    return dataclasses.replace(ablations.base_job(ablations.output_dir / row, dataset, steps), **overrides)


def peer_job(ablations: Ablations, labelled: Path) -> MainJob:
    """The multi_task_dit row as a main job's settings (paths, steps, evaluation); its training
    directory carries the policy's name where an MDT job's carries the preset's."""
    steps = round(ablations.steps / ablations.peer_step_cost)
    return dataclasses.replace(ablations.base_job(ablations.output_dir / PEER_ROW, labelled, steps), preset=PEER_ROW)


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


def random_clip_text_tower(path: Path, seed: int = TEXT_TOWER_SEED) -> None:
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


def labelled_dataset(ablations: Ablations, dataset: Path) -> Path:
    """Where the row multi_task_dit's training data, the labelled frames of `dataset`, goes."""
    return ablations.output_dir / f"labelled_{dataset.name}_joined_state"


def run_peer_row(ablations: Ablations, dataset: Path) -> None:
    """Export the labelled frames, build the text tower, train multi_task_dit and evaluate it, each
    step skipped when it finished with the same settings."""
    labelled = labelled_dataset(ablations, dataset)
    run_once(
        labelled,
        {"source": input_settings(dataset), "joined_state": True},
        lambda: export_labelled(dataset, labelled, f"local/{labelled.name}", joined_state=True),
    )
    text_tower = ablations.output_dir / "random_clip_text"
    tower = {**CLIP_STAND_IN, "seed": TEXT_TOWER_SEED}
    run_once(text_tower, tower, lambda: random_clip_text_tower(text_tower, TEXT_TOWER_SEED))
    job = peer_job(ablations, labelled)
    paths = main_job.JobPaths.of(job)
    job.output_dir.mkdir(parents=True, exist_ok=True)
    path = timings_file(job, "language")
    with main_job.stage(main_job.read_timings(path), path, "training"):
        policy = peer_policy_args(job.device, text_tower.absolute())
        env = ["--env.joined_state=true"]
        main_job.train(job, labelled, paths.train_dir, job.steps, policy_args=policy, env_args=env)
    evaluate_row(job, goal_types=("language", "train_language"))


def timings_file(job: MainJob, goal_type: str) -> Path:
    """The job's own timings.json, or another file for evaluations with another goal type."""
    return job.output_dir / ("timings.json" if goal_type == "language" else f"timings_{goal_type}.json")


def evaluate_row(job: MainJob, goal_types: tuple[str, ...]) -> None:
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


def row_result(job: MainJob) -> dict | None:
    """A row's numbers from its evaluations and timings; None while it is unfinished. With our
    training paraphrases where those evaluations exist (`train_language`)."""
    paths = main_job.JobPaths.of(job)
    result = None
    for goal_type in ("language", "train_language"):
        chains_path, tasks_path = (path / "eval_info.json" for path in eval_dirs(paths, goal_type))
        if not (chains_path.exists() and tasks_path.exists()):
            break
        chains = calvin_table(json.loads(chains_path.read_text()))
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


def run_job(ablations: Ablations) -> None:
    """Every row of `ablations.rows` (each skipped or resumed where its output exists), then the table
    and plot of every finished row, also those of earlier runs with other rows."""
    ablations.output_dir.mkdir(parents=True, exist_ok=True)
    data_job = MainJob(
        output_dir=ablations.output_dir,
        frames=ablations.frames,
        action_mode=ablations.action_mode,
        language_windows=ablations.language_windows,
        seed=0,
    )
    dataset = main_job.JobPaths.of(data_job).dataset  # named as the main job names its generated data
    main_job.play_data_stage(data_job, dataset)
    for row in ablations.rows:
        if row == PEER_ROW:
            print(f"== {row}: LeRobot's multi_task_dit on the labelled frames", flush=True)
            run_peer_row(ablations, dataset)
            continue
        job = row_job(ablations, row, dataset)
        print(f"== {row}: the main job with {ROWS[row] or 'its defaults'}, {job.steps} steps", flush=True)
        main_job.run_job(job)
        if row in TRAIN_LANGUAGE_ROWS:
            evaluate_row(job, goal_types=("train_language",))
    jobs = {row: row_job(ablations, row, dataset) for row in ROWS}
    if labelled_dataset(ablations, dataset).exists():
        jobs[PEER_ROW] = peer_job(ablations, labelled_dataset(ablations, dataset))
    results = {row: row_result(job) for row, job in jobs.items()}
    results = {row: result for row, result in results.items() if result is not None}
    table = format_rows(results)
    (ablations.output_dir / "ablations.md").write_text(table + "\n")
    plot_rows(results, ablations.output_dir / "ablations.png")
    print(table)
    print(f"\ntable: {ablations.output_dir / 'ablations.md'}, plot: {ablations.output_dir / 'ablations.png'}")


def main(argv: list[str] | None = None) -> None:
    run_job(parse_args(argv))


if __name__ == "__main__":
    main()
