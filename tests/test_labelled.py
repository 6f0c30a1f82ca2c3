"""The labelled part of a play dataset as a dataset of its own (gym_calvin/data/labelled.py)."""

import numpy as np
import pytest
from lerobot.datasets import LeRobotDataset

from gym_calvin.data.dataset import (
    ABSOLUTE_ACTION,
    ACTION,
    ENVIRONMENT_STATE,
    ENVIRONMENT_STATE_NAMES,
    GRIPPER_DEPTH,
    GRIPPER_IMAGE,
    STATE,
    STATE_NAMES,
    STATIC_DEPTH,
    STATIC_IMAGE,
    LanguageWindow,
    PlayDatasetWriter,
    read_language_annotations,
)
from gym_calvin.data.labelled import Stretch, export_labelled, labelled_stretches
from gym_calvin.data.synthetic import write_synthetic_play_dataset


def test_stretches_are_runs_of_one_task_within_one_episode():
    episodes = np.array([0, 0, 0, 0, 0, 1, 1, 1, 1])
    tasks = ["", "a", "a", "b", "b", "b", "b", "", "a"]
    assert labelled_stretches(episodes, tasks) == [
        Stretch(0, 1, 2, "a"),
        Stretch(0, 3, 4, "b"),
        Stretch(1, 5, 6, "b"),  # the same task across an episode boundary: two stretches
        Stretch(1, 8, 8, "a"),
    ]
    assert labelled_stretches(np.zeros(3, int), ["", "", ""]) == []


def test_export_keeps_the_labelled_frames_as_episodes_with_the_scene_in_the_state(tmp_path):
    play = write_synthetic_play_dataset(tmp_path / "play", num_episodes=4, frames_per_episode=20, cameras=False)
    out = tmp_path / "labelled"
    assert export_labelled(play, out, "local/labelled", joined_state=True) == 4 * 16
    source, labelled = LeRobotDataset("local/play", root=play), LeRobotDataset("local/labelled", root=out)
    assert ENVIRONMENT_STATE not in labelled.meta.features
    assert labelled.meta.features[STATE]["names"] == [*STATE_NAMES, *ENVIRONMENT_STATE_NAMES]
    assert labelled.meta.total_episodes == 4 and len(labelled) == 64
    for episode in range(4):
        for frame in range(16):
            row, source_row = episode * 16 + frame, episode * 20 + 4 + frame  # the last 16 of 20 are labelled
            got, want = labelled[row], source[source_row]
            assert got["task"] == want["task"] != ""
            assert (got["episode_index"], got["frame_index"]) == (episode, frame)
            expected_state = np.concatenate([want[STATE].numpy(), want[ENVIRONMENT_STATE].numpy()])
            np.testing.assert_array_equal(got[STATE].numpy(), expected_state)
            for key in (ACTION, ABSOLUTE_ACTION):
                np.testing.assert_array_equal(got[key].numpy(), want[key].numpy())
    windows = read_language_annotations(out)
    assert list(windows.start_index) == [0, 16, 32, 48] and list(windows.end_index) == [15, 31, 47, 63]
    assert list(windows.task_name) == list(read_language_annotations(play).task_name)


def test_export_of_a_camera_dataset_carries_its_images(tmp_path):
    play = write_synthetic_play_dataset(
        tmp_path / "play", num_episodes=2, frames_per_episode=6, labelled_window=3, cameras=True
    )
    out = tmp_path / "labelled"
    assert export_labelled(play, out, "local/labelled") == 6
    source, labelled = LeRobotDataset("local/play", root=play), LeRobotDataset("local/labelled", root=out)
    assert labelled.meta.features[ENVIRONMENT_STATE]["shape"] == (24,)
    for row, source_row in zip(range(6), (3, 4, 5, 9, 10, 11), strict=True):
        for key in (STATIC_IMAGE, GRIPPER_IMAGE):  # decoded, re-encoded and decoded again
            difference = np.abs(labelled[row][key].numpy() - source[source_row][key].numpy())
            assert difference.mean() < 2 / 255, key


def test_export_carries_depth_maps(tmp_path):
    play = tmp_path / "play"
    with PlayDatasetWriter(play, "local/play", cameras=False, depth=True) as writer:
        for step in range(4):
            writer.add_frame(
                {
                    STATE: np.full(15, step, np.float32),
                    ENVIRONMENT_STATE: np.full(24, -step, np.float32),
                    ACTION: np.zeros(7, np.float32),
                    ABSOLUTE_ACTION: np.zeros(7, np.float32),
                    STATIC_DEPTH: np.full((200, 200), 1 + step / 10, np.float32),
                    GRIPPER_DEPTH: np.full((84, 84), step / 10, np.float32),
                }
            )
        writer.save_episode(windows=[LanguageWindow(2, 3, "open_drawer", "open the drawer")])
    assert export_labelled(play, tmp_path / "labelled", "local/labelled") == 2
    labelled = LeRobotDataset("local/labelled", root=tmp_path / "labelled")
    for row, step in enumerate((2, 3)):
        np.testing.assert_array_equal(
            labelled[row][STATIC_DEPTH].numpy(), np.full((200, 200), 1 + step / 10, np.float32)
        )
        np.testing.assert_array_equal(labelled[row][GRIPPER_DEPTH].numpy(), np.full((84, 84), step / 10, np.float32))


def test_export_refuses_unlabelled_data_and_keeps_what_is_at_its_target(tmp_path):
    play = tmp_path / "play"
    with PlayDatasetWriter(play, "local/play", cameras=False) as writer:
        for step in range(4):
            frame = {key: np.full(n, step, np.float32) for key, n in ((STATE, 15), (ENVIRONMENT_STATE, 24))}
            writer.add_frame({**frame, ACTION: np.zeros(7, np.float32), ABSOLUTE_ACTION: np.zeros(7, np.float32)})
        writer.save_episode()
    with pytest.raises(ValueError, match="no labelled frames"):
        export_labelled(play, tmp_path / "out", "local/out")
    labelled_play = write_synthetic_play_dataset(tmp_path / "labelled_play", num_episodes=1, cameras=False)
    target = tmp_path / "mine"
    target.mkdir()
    (target / "notes.txt").write_text("keep")
    with pytest.raises(FileExistsError):
        export_labelled(labelled_play, target, "local/mine")
    assert (target / "notes.txt").read_text() == "keep"
    joined = tmp_path / "joined"
    export_labelled(labelled_play, joined, "local/joined", joined_state=True)
    with pytest.raises(ValueError, match="has no observation.environment_state"):
        export_labelled(joined, tmp_path / "again", "local/again")


def test_a_joined_state_writer_takes_the_two_states_apart_or_joined(tmp_path):
    root = tmp_path / "play"
    parts = {STATE: np.arange(15.0), ENVIRONMENT_STATE: 100 + np.arange(24.0)}
    actions = {ACTION: np.zeros(7), ABSOLUTE_ACTION: np.zeros(7)}
    with PlayDatasetWriter(root, "local/play", cameras=False, joined_state=True) as writer:
        writer.add_frame({**parts, **actions})
        writer.add_frame({STATE: np.concatenate(list(parts.values())), **actions})
        with pytest.raises(ValueError, match="observation.state'\\] has shape"):
            writer.add_frame({STATE: parts[STATE], **actions})
        writer.save_episode(windows=[LanguageWindow(0, 1, "open_drawer", "open the drawer")])
    dataset = LeRobotDataset("local/play", root=root)
    for row in range(2):
        np.testing.assert_array_equal(dataset[row][STATE].numpy(), np.concatenate(list(parts.values())))
