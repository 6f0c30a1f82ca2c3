"""A resumed job reuses only the stages that finished with its own settings (mdt_jobs.stage_settings):
the main job, the ablations and the learning curve, with the play-data generator, lerobot-train and
lerobot-eval replaced by stand-ins that write what each stage leaves behind."""

from __future__ import annotations

import dataclasses
import json
import re
from pathlib import Path

import pytest
from eval_infos import eval_info

from mdt_jobs import ablations, evaluation, main_job
from mdt_jobs.stage_settings import SUFFIX, settings_file

# lerobot-eval's eval_info.json with one chain (one subtask done) and one single-task episode (a success).
EVAL_INFO = eval_info(("long_horizon", 0, [1.0]), ("all_tasks", 0, [1.0]))
for _entry in EVAL_INFO["per_task"][1:]:
    _entry["metrics"]["successes"] = [True]


def flag(command: list[str], name: str) -> str:
    (value,) = [arg.partition("=")[2] for arg in command if arg.startswith(f"--{name}=")]
    return value


def dataset_stand_in(root: Path) -> None:
    """A folder that passes for a LeRobotDataset where only its path matters."""
    (root / "meta").mkdir(parents=True)
    (root / "meta" / "info.json").write_text("{}")


@pytest.fixture
def stages(monkeypatch) -> list[tuple[str, Path]]:
    """The stages the jobs ran, (kind, output), with stand-ins for the generator and the commands."""
    ran: list[tuple[str, Path]] = []

    def generate(root, repo_id, **settings):
        ran.append(("play data", Path(root)))
        dataset_stand_in(Path(root))

    def run(command, log, threads=None):
        out = Path(flag(command, "output_dir"))
        if command[0].endswith("lerobot-eval"):
            ran.append(("evaluation", out))
            out.mkdir(parents=True)
            (out / "eval_info.json").write_text(json.dumps(EVAL_INFO))
            return
        ran.append(("training", out))
        steps, save_freq = int(flag(command, "steps")), int(flag(command, "save_freq"))
        for name in [f"{step:06d}" for step in range(save_freq, steps + 1, save_freq)] + ["last"]:
            (out / "checkpoints" / name / "pretrained_model").mkdir(parents=True)

    def export_labelled(play_root, out_root, repo_id, **kwargs):
        ran.append(("labelled frames", Path(out_root)))
        dataset_stand_in(Path(out_root))

    def text_tower(path, seed=0):
        ran.append(("text tower", path))
        path.mkdir()

    monkeypatch.setattr(main_job, "generate", generate)
    monkeypatch.setattr(main_job, "run", run)
    monkeypatch.setattr(evaluation, "run", run)
    monkeypatch.setattr(ablations, "export_labelled", export_labelled)
    monkeypatch.setattr(ablations, "random_clip_text_tower", text_tower)
    return ran


def small_job(tmp_path: Path) -> main_job.MainJob:
    return main_job.MainJob(
        output_dir=tmp_path / "out", frames=1000, steps=10, chains=1, task_episodes=1, curve_checkpoints=1
    )


def refused(job: main_job.MainJob) -> str:
    """The error message of a resume that must stop."""
    with pytest.raises(SystemExit) as stopped:
        main_job.run_job(job)
    return str(stopped.value)


def test_a_resume_with_the_same_settings_skips_every_stage(tmp_path, stages):
    job = small_job(tmp_path)
    main_job.run_job(job)
    kinds = [kind for kind, _ in stages]
    # Chains and tasks of the last checkpoint, then of the one intermediate checkpoint.
    assert kinds == ["play data", "training"] + ["evaluation"] * 4
    assert all(settings_file(out).is_file() for _, out in stages)
    main_job.run_job(dataclasses.replace(job, data_workers=7))  # workers do not change the data
    assert [kind for kind, _ in stages] == kinds
    assert (job.output_dir / "results.md").is_file()


def test_a_resume_with_another_seed_names_the_seed(tmp_path, stages):
    job = small_job(tmp_path)
    main_job.run_job(job)
    message = refused(dataclasses.replace(job, seed=1))
    dataset = main_job.JobPaths.of(job).dataset
    assert f"{dataset} was made with other settings" in message
    assert "\n  seed: 0 -> 1\n" in message and "another --output-dir" in message and f"delete {dataset}" in message
    assert len(stages) == 6  # nothing ran again


def test_a_resume_with_other_frames_names_the_training_data(tmp_path, stages):
    job = small_job(tmp_path)
    main_job.run_job(job)
    message = refused(dataclasses.replace(job, frames=2000))
    assert f"{main_job.JobPaths.of(job).train_dir} was made with other settings" in message
    assert re.findall(r"^  (.*)$", message, re.MULTILINE) == ["dataset.frames: 1000 -> 2000"]
    assert [kind for kind, _ in stages[6:]] == ["play data"]  # the other frames' own data, then the error


def test_a_resume_in_another_scene_names_the_scene(tmp_path, stages):
    job = small_job(tmp_path)
    main_job.run_job(job)
    message = refused(dataclasses.replace(job, scene="A"))
    assert "  dataset.scene: D -> A\n" in message


def test_an_evaluation_with_other_settings_is_refused(tmp_path, stages):
    job = small_job(tmp_path)
    main_job.run_job(job)
    message = refused(dataclasses.replace(job, eval_batch_size=1, video_size=64))
    chains = main_job.JobPaths.of(job).chains
    assert f"{chains} was made with other settings" in message
    assert re.findall(r"^  (.*)$", message, re.MULTILINE) == ["env.render_size: 100 -> 64"]  # 1 episode, 1 env


def test_a_stage_without_a_settings_file_is_refused(tmp_path, stages):
    """Folders an older version of the job made, without the settings they were made with."""
    job = small_job(tmp_path)
    main_job.run_job(job)
    paths = main_job.JobPaths.of(job)
    settings_file(paths.tasks).unlink(missing_ok=True)
    message = refused(job)
    assert f"{paths.tasks} has no {paths.tasks.name}{SUFFIX}" in message and "another --output-dir" in message
    for path in job.output_dir.rglob(f"*{SUFFIX}"):
        path.unlink()
    assert f"{paths.dataset} has no" in refused(job)


def test_an_interrupted_stage_is_made_anew(tmp_path, stages, monkeypatch):
    job = small_job(tmp_path)
    finish = main_job.run

    def interrupted(command, log, threads=None):
        (Path(flag(command, "output_dir")) / "checkpoints" / "000005").mkdir(parents=True)
        raise KeyboardInterrupt

    monkeypatch.setattr(main_job, "run", interrupted)
    with pytest.raises(KeyboardInterrupt):
        main_job.run_job(job)
    train_dir = main_job.JobPaths.of(job).train_dir
    assert train_dir.is_dir() and json.loads(settings_file(train_dir).read_text())["complete"] is False
    monkeypatch.setattr(main_job, "run", finish)
    main_job.run_job(job)  # the half-made folder is not taken as done: trained again from scratch
    assert [kind for kind, _ in stages].count("training") == 1
    assert json.loads(settings_file(train_dir).read_text())["complete"] is True


def test_a_learning_curve_with_other_chains_is_refused(tmp_path, stages):
    run_dir = tmp_path / "run"
    for step in ("000005", "000010"):
        (run_dir / "checkpoints" / step / "pretrained_model").mkdir(parents=True)
    settings = evaluation.EvalSettings()
    evaluation.learning_curve(settings, run_dir, chains=1, task_episodes=0)
    evaluation.learning_curve(settings, run_dir, chains=1, task_episodes=0)
    assert len(stages) == 2
    with pytest.raises(SystemExit) as stopped:
        evaluation.learning_curve(settings, run_dir, chains=2, task_episodes=0)
    message = str(stopped.value)
    assert f"{run_dir / 'eval_chains_5'} was made with other settings" in message
    assert re.findall(r"^  (.*)$", message, re.MULTILINE) == ["eval.batch_size: 1 -> 2", "eval.n_episodes: 1 -> 2"]


def test_the_ablations_rows_and_peer_row_resume_their_finished_stages(tmp_path, stages):
    argv = ["--output-dir", str(tmp_path / "out"), "--frames", "1000", "--steps", "10", "--chains", "1"]
    argv += ["--task-episodes", "1", "--rows", "language_only", "multi_task_dit"]
    ablations.run_job(ablations.parse_args(argv))
    kinds = [kind for kind, _ in stages]
    # Each row's chains and tasks with CALVIN's sentences and with our training paraphrases.
    evaluations = ["evaluation"] * 4
    assert kinds == ["play data", "training", *evaluations, "labelled frames", "text tower", "training", *evaluations]
    ablations.run_job(ablations.parse_args(argv))
    assert [kind for kind, _ in stages] == kinds
    labelled = next(out for kind, out in stages if kind == "labelled frames")
    settings_file(labelled).unlink()  # as an older version of the ablations left it
    with pytest.raises(SystemExit, match=f"{labelled} has no {labelled.name}{SUFFIX}"):
        ablations.run_job(ablations.parse_args(argv))
