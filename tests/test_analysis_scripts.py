"""The job package: mdt_jobs.evaluation (checkpoint discovery, curve rows, table and plot), the main
job's and the ablations' settings and commands, and mdt_jobs.language_separability (evaluation
sentences against our paraphrases, offline MiniLM)."""

import json
import sys

import draccus
import pytest
import torch
from eval_infos import eval_info
from policy_helpers import raw_batch, tiny_policy

from gym_calvin.env_config import CalvinEnvConfig
from gym_calvin.protocol.language import EVAL_SENTENCES, TRAIN_SENTENCES
from lerobot_mdt import MDTConfig
from mdt_jobs import ablations, evaluation, language_separability
from mdt_jobs import main_job as main


def test_checkpoints_are_found_by_step_and_plotted(tmp_path):
    curve_script = evaluation
    for name in ("10000", "2000", "last", "4000"):
        (tmp_path / "checkpoints" / name / "pretrained_model").mkdir(parents=True)
    (tmp_path / "checkpoints" / "6000").mkdir()  # no pretrained_model: not a checkpoint
    found = curve_script.checkpoints(tmp_path)
    assert [step for step, _ in found] == [2000, 4000, 10000]
    assert found[0][1] == tmp_path / "checkpoints" / "2000" / "pretrained_model"
    curve = [
        {"step": s, "minutes": None, "chains": 10, "sr1": 0.1 * i, "avg_len": 0.2 * i} for i, (s, _) in enumerate(found)
    ]
    curve_script.plot_curve(curve, tmp_path / "curve.png")
    assert (tmp_path / "curve.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_curve_point_reads_chains_and_tasks_and_plots_against_minutes(tmp_path):
    curve_script = evaluation
    # Chains 500 and 501 (evaluation seed 1500): 2 and 0 subtasks completed.
    chains_info = eval_info(("long_horizon", 0, [2.0, 0.0]), seed=1500)
    tasks_info = _eval_info("all_tasks", [(0, [1.0, 0.0, 1.0]), (1, [0.0, 0.0, 0.0])])
    row = curve_script.curve_point(3000, chains_info, tasks_info, minutes=7.5)
    assert row["step"] == 3000 and row["minutes"] == 7.5 and row["chains"] == 2
    assert row["avg_len"] == pytest.approx(1.0) and row["sr1"] == pytest.approx(0.5)
    assert row["task_episodes"] == 3 and row["task_mean"] == pytest.approx(1 / 3)
    assert "single tasks 33.3% (3 per task)" in curve_script.format_point(row)
    assert "| 3000 | 7.5 | 2 | 1.00 | 50% | 33.3% (3 per task) |" in curve_script.format_curve([row])
    curve_script.plot_curve([row, {**row, "step": 6000, "minutes": 15.0}], tmp_path / "curve.png")
    assert (tmp_path / "curve.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_checkpoints_of_an_empty_run_is_a_clear_error(tmp_path):
    (tmp_path / "checkpoints").mkdir()
    with pytest.raises(SystemExit, match="no checkpoints"):
        evaluation.checkpoints(tmp_path)


def test_language_separability_compares_each_evaluation_sentence_with_the_paraphrases():
    rows = language_separability.separability(language_separability.sentence_embeddings())
    assert [row["task"] for row in rows] == list(TRAIN_SENTENCES)
    assert set(TRAIN_SENTENCES) == set(EVAL_SENTENCES)
    for row in rows:
        assert -1.0 <= row["other"] <= 1.0 and -1.0 <= row["own"] <= 1.0
        assert row["nearest_other"] != row["task"]
    # Opposite light switches share every word but one; the drawer's sentences are far from the rest.
    by_task = {row["task"]: row for row in rows}
    assert by_task["close_drawer"]["own"] > by_task["close_drawer"]["other"]
    assert by_task["turn_on_led"]["nearest_other"] == "turn_off_led"


def test_a_linear_probe_on_the_paraphrases_places_the_evaluation_sentences():
    """Trained on our paraphrases' frozen embeddings only, a linear classifier puts nearly every one of
    CALVIN's sentences in its own task: the encoder draws the distinctions the policy needs."""
    (wrong,) = language_separability.linear_probe(language_separability.sentence_embeddings(), seeds=1)
    assert all(task != other and task in TRAIN_SENTENCES and other in TRAIN_SENTENCES for task, other in wrong)
    assert len(wrong) <= 4


def test_a_policys_goal_tokens_are_compared_like_the_sentences(tmp_path):
    """A saved MDT policy's goal tokens of every paraphrase and evaluation sentence, through its own
    language tower and goal projection: unit vectors, one per sentence, ready for `separability`."""
    policy, pre, _ = tiny_policy("cpu")
    policy.save_pretrained(tmp_path)
    tasks, owners, paraphrases, evaluation = language_separability.policy_goal_tokens(str(tmp_path))
    assert tasks == list(TRAIN_SENTENCES) and len(owners) == len(paraphrases) == sum(map(len, TRAIN_SENTENCES.values()))
    assert evaluation.shape == (len(tasks), policy.config.hidden_dim) == (len(tasks), paraphrases.shape[1])
    assert torch.allclose(paraphrases.norm(dim=-1), torch.ones(len(paraphrases)))
    # The token the policy acts on for the first task's evaluation sentence, through its preprocessor.
    batch = pre(raw_batch(policy.config, batch_size=1, tasks=[EVAL_SENTENCES[tasks[0]]]))
    with torch.no_grad():
        token = policy.model.language_goal_token(policy.goals.text_embeddings(batch, torch.tensor([0])))
    assert torch.allclose(torch.nn.functional.normalize(token.squeeze(1), dim=-1)[0], evaluation[0], atol=1e-5)
    rows = language_separability.separability((tasks, owners, paraphrases, evaluation))
    assert [row["task"] for row in rows] == tasks


def test_main_job_timings_survive_a_resumed_run(tmp_path):
    timings = {"play data": 250.0}
    with main.stage(timings, tmp_path / "timings.json", "play data"):  # output found: returns at once
        pass
    with main.stage(timings, tmp_path / "timings.json", "training"):
        main.time.sleep(1.1)
    assert timings["play data"] == 250.0 and timings["training"] >= 1.1
    assert json.loads((tmp_path / "timings.json").read_text()) == timings
    table = main.format_timings({**timings, "learning curve": 600.0})
    assert "| play data | 4.2 |" in table and "| learning curve | 10.0 |" in table
    assert f"| data + training + evaluation | {(250.0 + timings['training']) / 60:.1f} |" in table


def test_the_eval_commands_env_settings_are_the_calvin_env_configs(tmp_path):
    """Every --env.* flag of the main job's lerobot-eval command parses into CalvinEnvConfig."""
    settings = evaluation.EvalSettings(seed=1500, video_size=64)
    command = evaluation.eval_command(settings, tmp_path, "open_drawer", 5, tmp_path / "out", "train_language")
    flags = [arg.removeprefix("--env.") for arg in command if arg.startswith("--env.") and arg != "--env.type=calvin"]
    config = draccus.parse(CalvinEnvConfig, args=[f"--{flag}" for flag in flags])
    assert (config.task, config.goal_type, config.render_size, config.obs_type, config.action_mode) == (
        "open_drawer",
        "train_language",
        64,
        "state",
        "relative",  # a checkpoint without train_config.json: CALVIN's relative actions
    )
    assert "--seed=1500" in command and "--eval.batch_size=2" in command


def test_a_checkpoint_is_evaluated_in_the_env_settings_it_was_trained_with(tmp_path):
    (tmp_path / "train_config.json").write_text(
        json.dumps({"env": {"type": "calvin", "action_mode": "absolute_rotvec", "joined_state": True}})
    )
    command = evaluation.eval_command(evaluation.EvalSettings(), tmp_path, "long_horizon", 10, tmp_path / "out")
    assert "--env.action_mode=absolute_rotvec" in command and "--env.joined_state=true" in command
    (tmp_path / "train_config.json").write_text(json.dumps({"env": None}))  # trained without an env config
    assert evaluation.trained_env(tmp_path) == {"action_mode": "relative", "joined_state": False}


def test_the_train_commands_policy_settings_are_mdt_config_fields(tmp_path):
    """Every --policy.* flag of the main job's training command parses into MDTConfig, with the job's goals."""
    for argv, goals in (([], "language_only"), (["--goal-modalities", "both"], "both")):
        args = main.parse_args(argv)
        command, _ = main.train_command(args, tmp_path / "data", tmp_path / "train", save_freq=100)
        flags = [arg.removeprefix("--policy.") for arg in command if arg.startswith("--policy.")]
        config = draccus.parse(MDTConfig, args=[f"--{flag}" for flag in flags if not flag.startswith("type=")])
        assert (config.preset, config.goal_modalities, config.binary_gripper) == ("cpu", goals, True)


def test_the_job_trains_with_mdts_trainer_unless_the_plain_lerobot_train_is_asked_for(tmp_path, capsys):
    mdt = [sys.executable, "-m", "lerobot_mdt.train"]
    for extra, entry, workers in (
        ([], mdt, "0"),  # state-only frames in memory
        (["--cameras"], mdt, "1"),  # LeRobot's reader
        (["--loader", "lerobot", "--goal-modalities", "both"], [str(evaluation.BIN / "lerobot-train")], "1"),
    ):
        job = main.parse_args(["--output-dir", str(tmp_path), *extra])
        command, _ = main.train_command(job, tmp_path / "data", tmp_path / "train", save_freq=100)
        assert command[: len(entry)] == entry and f"--num_workers={workers}" in command
    with pytest.raises(SystemExit):  # the plain trainer's batches hold unlabelled frames
        main.parse_args(["--loader", "lerobot"])
    assert "--loader lerobot runs the plain lerobot-train" in capsys.readouterr().err


def _eval_info(suite: str, per_episode: list[tuple[int, list[float]]]) -> dict:
    """lerobot-eval's eval_info.json: per task id, the episodes' summed rewards (a success where positive)."""
    info = eval_info(*((suite, task_id, rewards) for task_id, rewards in per_episode))
    for entry in info["per_task"]:
        entry["metrics"]["successes"] = [x > 0 for x in entry["metrics"]["sum_rewards"]]
    return info


def test_ablation_step_costs_are_passed_in(tmp_path, dataset_stub):
    argv = ["--output-dir", str(tmp_path / "out"), "--steps", "6000"]
    args = ablations.parse_args([*argv, "--both-passes-step-cost", "3", "--peer-step-cost", "2.5"])
    assert ablations.row_job(args, "both", dataset_stub).steps == 2000
    assert ablations.row_job(args, "language_only", dataset_stub).steps == 6000
    assert ablations.peer_job(args, dataset_stub).steps == 2400
    with pytest.raises(SystemExit):
        ablations.parse_args([*argv, "--peer-step-cost", "0"])


def test_ablation_rows_train_for_the_same_time_on_one_dataset(tmp_path, dataset_stub):
    dataset = dataset_stub
    args = ablations.parse_args(["--output-dir", str(tmp_path / "out"), "--steps", "6000"])
    for row, overrides in ablations.ROWS.items():
        goals, fields, seed = (
            overrides.get(k, d) for k, d in (("goal_modalities", "language_only"), ("policy_arg", ()), ("seed", 0))
        )
        job = ablations.row_job(args, row, dataset)
        assert (job.dataset, job.goal_modalities, job.seed, job.curve_checkpoints) == (dataset, goals, seed, 0)
        assert job.output_dir == tmp_path / "out" / row and job.policy_arg == fields
        assert job.steps == (6000 if goals == "language_only" else 3000)
        command, _ = main.train_command(job, dataset, tmp_path / "train", save_freq=job.steps)
        flags = [a.removeprefix("--policy.") for a in command if a.startswith("--policy.") and a != "--policy.type=mdt"]
        config = draccus.parse(MDTConfig, args=[f"--{flag}" for flag in flags])
        assert config.goal_modalities == goals
        for field in fields:
            name, value = field.split("=")
            assert str(getattr(config, name)).lower() == value
    with pytest.raises(SystemExit):
        main.parse_args(["--dataset", str(tmp_path / "missing")])


def test_ablation_table_and_plot_from_finished_rows(tmp_path, dataset_stub):
    dataset = dataset_stub
    args = ablations.parse_args(["--output-dir", str(tmp_path / "out"), "--steps", "6000"])
    jobs = {row: ablations.row_job(args, row, dataset) for row in ("both", "language_only")}
    for row, (completed, task_successes) in {"both": (1.0, 1), "language_only": (3.0, 2)}.items():
        paths = main.JobPaths.of(jobs[row])
        for path, info in (
            (paths.chains, _eval_info("long_horizon", [(0, [completed, 0.0])])),
            (paths.tasks, _eval_info("all_tasks", [(0, [1.0] * task_successes + [0.0] * (2 - task_successes))])),
        ):
            path.mkdir(parents=True)
            (path / "eval_info.json").write_text(json.dumps(info))
        (jobs[row].output_dir / "timings.json").write_text(json.dumps({"training": 600.0}))
    paraphrases = ablations.eval_dirs(main.JobPaths.of(jobs["language_only"]), "train_language")
    for path, info in zip(
        paraphrases,
        (_eval_info("long_horizon", [(0, [2.0, 2.0])]), _eval_info("all_tasks", [(0, [1.0, 0.0])])),
        strict=True,
    ):
        path.mkdir(parents=True)
        (path / "eval_info.json").write_text(json.dumps(info))
    assert ablations.row_result(ablations.row_job(args, "both_uniform_goals", dataset)) is None
    results = {row: ablations.row_result(job) for row, job in jobs.items()}
    assert results["language_only"]["avg_len"] == 1.5 and results["both"]["avg_len"] == 0.5
    assert results["language_only"]["task_success"] == 1.0 and results["both"]["task_success"] == 0.5
    assert results["language_only"]["train_language"]["avg_len"] == 2.0 and "train_language" not in results["both"]
    table = ablations.format_rows(results).splitlines()
    assert "| language_only | 6,000 | 10.0 | 50% / 50% / 50% / 0% / 0% | 1.50 | 100.0% | 2.00 | 50.0% |" in table
    assert "| both | 3,000 | 10.0 | 50% / 0% / 0% / 0% / 0% | 0.50 | 50.0% | - | - |" in table
    ablations.plot_rows(results, tmp_path / "rows.png")
    assert (tmp_path / "rows.png").stat().st_size > 0


def test_a_job_resumed_with_other_settings_trains_and_evaluates_anew(tmp_path):
    """The training and evaluation directories' names carry the main settings that change what they hold
    (each stage's settings file the others: tests/test_job_resume.py)."""
    base = ["--output-dir", str(tmp_path)]
    paths = {
        main.JobPaths.of(main.parse_args(base + extra))
        for extra in (
            [],
            ["--steps", "5000"],
            ["--goal-modalities", "both"],
            ["--language-windows", "calvin"],
            ["--policy-arg", "goal_sampling=uniform"],
            ["--eval-seed", "1500"],
            ["--chains", "50"],
            ["--suite", "open_drawer,close_drawer"],
            ["--attention-backend", "auto"],
        )
    }
    assert len({p.train_dir for p in paths}) == 6 and len({(p.chains, p.tasks) for p in paths}) == 9
    assert len({p.dataset for p in paths}) == 2
    assert all(p.chains.parent == p.train_dir == p.tasks.parent for p in paths)
    for bad in ("goal_sampling", "no_such_field=1", "goal_modalities=both", "preset=paper_d", "attention_backend=auto"):
        with pytest.raises(SystemExit):
            main.parse_args(base + ["--policy-arg", bad])


def test_the_job_trains_with_the_math_attention_kernel_on_the_cpu_only(tmp_path):
    kernels = {}
    for extra in (
        [],
        ["--device", "cuda"],
        ["--attention-backend", "auto"],
        ["--device", "cuda", "--attention-backend", "math"],
    ):
        job = main.parse_args(["--output-dir", str(tmp_path), *extra])
        (kernel,) = [arg for arg in main.mdt_policy_args(job) if arg.startswith("--policy.attention_backend=")]
        kernels[" ".join(extra)] = (
            kernel.partition("=")[2],
            main.JobPaths.of(job).train_dir.name.endswith("_math_attention"),
        )
    assert kernels == {
        "": ("math", True),
        "--device cuda": ("auto", False),
        "--attention-backend auto": ("auto", False),
        "--device cuda --attention-backend math": ("math", True),
    }


def test_the_ablations_play_data_is_the_main_jobs_state_only_data(tmp_path, monkeypatch):
    calls = []
    monkeypatch.setattr(main, "generate", lambda root, repo_id, **kwargs: calls.append((root, repo_id, kwargs)))
    main.generate_play_data(main.parse_args(["--frames=1000", "--action-mode=absolute_rotvec", "--seed=0"]), tmp_path)
    ((root, repo_id, kwargs),) = calls
    assert (root, repo_id) == (tmp_path, f"local/{tmp_path.name}")
    assert (kwargs["scene"], kwargs["num_frames"], kwargs["cameras"], kwargs["seed"]) == ("D", 1000, False, 0)
    assert (kwargs["action_mode"], kwargs["language_windows"]) == ("absolute_rotvec", "attempt")
