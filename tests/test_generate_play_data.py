"""The play-data command (`calvin-play-data`, `gym_calvin.play.cli`): short state-only and camera runs
load as LeRobot datasets."""

from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from lerobot.datasets import LeRobotDataset

from gym_calvin.data.dataset import (
    ABSOLUTE_ACTION,
    ACTION,
    ENVIRONMENT_STATE,
    GRIPPER_IMAGE,
    STATE,
    STATIC_IMAGE,
    LanguageWindow,
    play_features,
    read_language_annotations,
)
from gym_calvin.play import generate as play_generate
from gym_calvin.play.agent import MAX_TASK_STEPS, WINDOW_LENGTH, PlayEpisode
from gym_calvin.protocol.language import EVAL_SENTENCES, TRAIN_SENTENCES
from gym_calvin.protocol.task_specs import TASK_NAMES
from gym_calvin.sim.action_modes import ACTION_MODES


@pytest.fixture(scope="module")
def script():
    from gym_calvin.play import cli

    return cli


@pytest.fixture
def generator():
    return play_generate


def check_language(root: Path, dataset: LeRobotDataset) -> int:
    """Windows lie inside their episodes and span at least CALVIN's 64 frames (fewer only from the
    episode's start) and at most one attempt; per-frame task is non-empty exactly inside windows;
    sentences are training paraphrases, never evaluation ones."""
    windows = read_language_annotations(root)
    names = {int(i): name for name, i in zip(dataset.meta.tasks.index, dataset.meta.tasks["task_index"], strict=True)}
    tasks = np.array([names[int(i)] for i in dataset.hf_dataset["task_index"]])
    index = np.asarray(dataset.hf_dataset["index"])
    episodes = np.asarray(dataset.hf_dataset["episode_index"])
    inside = np.zeros(len(index), dtype=bool)
    eval_sentences = set(EVAL_SENTENCES.values())
    for window in windows.itertuples():
        assert window.sentence in TRAIN_SENTENCES[window.task_name]
        assert window.sentence not in eval_sentences
        span = (index >= window.start_index) & (index <= window.end_index)
        episode_start = index[episodes == window.episode_index].min()
        assert min(WINDOW_LENGTH, window.end_index - episode_start + 1) <= span.sum() <= MAX_TASK_STEPS
        assert set(episodes[span]) == {window.episode_index}
        inside |= span
    assert np.all((tasks != "") == inside)
    return len(windows)


def test_state_only_run_writes_a_valid_dataset(generator, script, tmp_path, capsys):
    root = tmp_path / "play"
    script.main(
        [
            "--output-root",
            str(root),
            "--repo-id",
            "test/play",
            "--num-frames",
            "500",
            "--episode-length",
            "250",
            "--labelled-fraction",
            "1.0",
            "--state-only",
            "--seed",
            "3",
            "--language-windows",
            "attempt",
        ]
    )
    dataset = LeRobotDataset("test/play", root=root)
    assert dataset.fps == 30
    # Episodes end after their last whole task attempt, so 500 frames take more than two of 250.
    assert dataset.num_frames == 500 and dataset.num_episodes >= 2
    assert set(dataset.meta.features) >= {STATE, ENVIRONMENT_STATE, ACTION, ABSOLUTE_ACTION}
    assert STATIC_IMAGE not in dataset.meta.features and GRIPPER_IMAGE not in dataset.meta.features
    for episode in range(dataset.num_episodes):
        meta = dataset.meta.episodes[episode]
        assert 0 < meta["dataset_to_index"] - meta["dataset_from_index"] <= 250
    actions = np.stack(dataset.hf_dataset[ACTION])
    assert np.all(np.abs(actions) <= 1.0) and set(np.unique(actions[:, 6])) <= {-1.0, 1.0}
    assert np.abs(actions[:, :3]).max() > 0.5, "the robot moves"
    # labelled fraction 1.0 asks for more windows than completed tasks: every completion is labelled.
    windows = check_language(root, dataset)
    assert windows >= 2
    annotations = read_language_annotations(root)
    spans = annotations.end_index - annotations.start_index + 1
    assert spans.max() > WINDOW_LENGTH, "an attempt longer than CALVIN's window is labelled whole"
    assert f"500 frames, {windows} completed tasks, {windows} language windows" in capsys.readouterr().out
    assert "every completed task is labelled" in generator.density_report(500, windows, windows, 1.0)
    assert "every completed" not in generator.density_report(1000, 3, 12, 0.003)
    # The same seed gives the same data; an existing dataset needs --overwrite.
    with pytest.raises(SystemExit):
        script.main(["--output-root", str(root), "--repo-id", "test/play", "--num-episodes", "1", "--state-only"])


def test_camera_run_records_both_images_and_default_density(generator, tmp_path):
    root = generator.generate(
        tmp_path / "play_cams",
        "test/play_cams",
        scene="A",
        num_episodes=1,
        episode_length=90,
        seed=1,
        cameras=True,
        progress=False,
    )
    dataset = LeRobotDataset("test/play_cams", root=root)
    assert 45 < dataset.num_frames <= 90 and dataset.fps == 30  # ends after its last whole attempt
    frame = dataset[45]
    assert tuple(frame[STATIC_IMAGE].shape) == (3, 200, 200)
    assert tuple(frame[GRIPPER_IMAGE].shape) == (3, 84, 84)
    assert frame[STATIC_IMAGE].std() > 0.05
    check_language(root, dataset)


def test_windows_are_chosen_to_keep_up_the_asked_density(generator):
    windows = [LanguageWindow(end - 63, end, "open_drawer", "pull the drawer open") for end in (70, 150, 260, 400)]
    rng = np.random.default_rng(0)
    assert generator.choose_windows(windows, 9, rng) == windows  # fewer completions than asked: all
    assert generator.choose_windows(windows, 0, rng) == generator.choose_windows(windows, -2, rng) == []
    chosen = generator.choose_windows(windows, 2, rng)
    assert len(chosen) == 2 and set(chosen) <= set(windows)
    assert [w.end for w in chosen] == sorted(w.end for w in chosen)
    # Over many draws every completion is equally likely to be labelled.
    counts = Counter(w.end for _ in range(2000) for w in generator.choose_windows(windows, 1, rng))
    assert set(counts) == {70, 150, 260, 400} and min(counts.values()) > 400


def test_a_burst_of_completions_makes_up_for_a_later_lull(generator):
    # 20 episodes of 1000 frames at 0.01 windows per frame: 15 completions each in the first 10,
    # 6 in the last 10; 210 completions for 200 asked windows.
    f, length, completions = 0.01, 1000, [15] * 10 + [6] * 10
    windows = greedy = 0
    for i, done in enumerate(completions, start=1):
        to_come = (len(completions) - i) * length
        windows += min(max(generator.windows_wanted(f, i * length, to_come, windows), 0), done)
        greedy += min(max(round(f * i * length) - greedy, 0), done)
        if i == 10:  # the burst is labelled up to LEAD_FRAMES' worth of windows ahead
            assert windows == round(f * (10 * length + generator.LEAD_FRAMES)) == 150
    assert windows == 200  # the asked density exactly, where the greedy count ends 40 short
    assert greedy == 160
    # With nothing still to come there is no lead: the running count alone.
    assert generator.windows_wanted(f, 5000, 0, 45) == 5


def fake_play_episodes(completions: list[int], length: int):
    """A stand-in for play_episode_job: episode i has `length` frames and completions[i] tasks."""
    played = iter(completions)

    def play(job):
        frames = {
            key: np.zeros((length, *spec["shape"]), np.float32) for key, spec in play_features(cameras=False).items()
        }
        ends = np.linspace(70, length - 1, next(played), dtype=int)
        windows = [LanguageWindow(end - 63, end, "open_drawer", "pull the drawer open") for end in ends]
        return PlayEpisode(frames, windows, [(int(end), "open_drawer") for end in ends])

    return play


@pytest.mark.parametrize("size", ["--num-frames", "--num-episodes"])
def test_generator_labels_the_asked_density_when_completions_come_in_bursts(generator, tmp_path, monkeypatch, size):
    # 12 episodes of 200 frames: 5 completions in each of the first 6, 1 in each of the last 6; at
    # 0.01 per frame the 2,400 frames ask for 24 windows (the greedy count labels 6 x 2 + 6 x 1 = 18).
    # All 2,400 frames are within LEAD_FRAMES: the burst is labelled until the asked 24 are reached.
    monkeypatch.setattr(generator, "play_episode_job", fake_play_episodes([5] * 6 + [1] * 6, 200))
    root = tmp_path / "play"
    generator.generate(
        root,
        "test/play",
        num_frames=2400 if size == "--num-frames" else None,
        num_episodes=12 if size == "--num-episodes" else None,
        episode_length=200,
        labelled_fraction=0.01,
        cameras=False,
        progress=False,
    )
    windows = read_language_annotations(root)
    assert len(windows) == 24
    per_episode = windows["episode_index"].value_counts().reindex(range(12), fill_value=0).tolist()
    assert per_episode == [5, 5, 5, 5, 4] + [0] * 7


def test_task_weights_favour_the_tasks_completed_least(generator):
    assert set(generator.task_weights(Counter()).values()) == {1.0}  # nothing done yet: uniform
    counts = Counter({task: 10 for task in TASK_NAMES})
    counts.update({"open_drawer": 30, "lift_red_block_drawer": -9})
    weights = generator.task_weights(counts)
    assert set(weights) == set(TASK_NAMES)
    assert weights["lift_red_block_drawer"] > weights["rotate_red_block_left"] > weights["open_drawer"]
    rare = generator.task_weights(Counter({"open_drawer": 10_000}))
    assert rare["open_drawer"] == 1 / generator.MAX_TASK_WEIGHT and rare["close_drawer"] == generator.MAX_TASK_WEIGHT


def test_bad_arguments_raise_clear_errors(generator, tmp_path):
    with pytest.raises(ValueError, match="exactly one"):
        generator.generate(tmp_path / "x", "test/x", num_frames=10, num_episodes=1)
    with pytest.raises(ValueError, match="scene"):
        generator.generate(tmp_path / "x", "test/x", scene="E", num_frames=10)
    with pytest.raises(ValueError, match="labelled_fraction"):
        generator.generate(tmp_path / "x", "test/x", num_frames=10, labelled_fraction=2.0)
    assert not (tmp_path / "x").exists()


def test_absolute_rotvec_data_is_the_same_play_with_the_absolute_pose_as_action(script, tmp_path):
    def run(mode: str) -> LeRobotDataset:
        root = tmp_path / mode
        args = ["--output-root", str(root), "--repo-id", "test/play", "--num-frames", "200", "--episode-length", "200"]
        script.main([*args, "--state-only", "--seed", "4", "--action-mode", mode])
        return LeRobotDataset("test/play", root=root)

    relative, rotvec = run("relative"), run("absolute_rotvec")
    absolute = np.stack(relative.hf_dataset[ABSOLUTE_ACTION])
    np.testing.assert_array_equal(np.stack(rotvec.hf_dataset[ABSOLUTE_ACTION]), absolute)
    np.testing.assert_array_equal(np.stack(rotvec.hf_dataset[STATE]), np.stack(relative.hf_dataset[STATE]))
    np.testing.assert_allclose(
        np.stack(rotvec.hf_dataset[ACTION]), ACTION_MODES["absolute_rotvec"].from_absolute(absolute), atol=1e-6
    )
