"""The play-dataset schema and PlayDatasetWriter (gym_calvin/data/dataset.py)."""

import os
import signal
import subprocess
import sys
from pathlib import Path

import datasets
import numpy as np
import pytest
from lerobot.datasets import LeRobotDataset

from gym_calvin.data.dataset import (
    ABSOLUTE_ACTION,
    ACTION,
    ENVIRONMENT_STATE,
    ENVIRONMENT_STATE_NAMES,
    FPS,
    GRIPPER_DEPTH,
    GRIPPER_IMAGE,
    STATE,
    STATE_NAMES,
    STATIC_DEPTH,
    STATIC_IMAGE,
    LanguageWindow,
    PlayDatasetWriter,
    frame_tasks,
    play_features,
    read_language_annotations,
)

REPO_ID = "test/play"


def state_frame(step: int, depth: bool = False) -> dict[str, np.ndarray]:
    """A state-only frame whose values encode `step`; vectors in float64 as a simulator gives them."""
    frame = {
        STATE: step + np.arange(15) / 100,
        ENVIRONMENT_STATE: -step + np.arange(24) / 100,
        ACTION: np.full(7, step / 1000),
        ABSOLUTE_ACTION: np.arange(7, dtype=np.float32) * step,
    }
    if depth:
        frame[STATIC_DEPTH] = np.full((200, 200), 1 + step / 10, np.float32)
        frame[GRIPPER_DEPTH] = np.full((84, 84), step / 10, np.float32)
    return frame


def no_partial_dirs(parent) -> bool:
    return not any(path.name.endswith(".partial") for path in parent.iterdir())


def test_features_follow_the_schema():
    features = play_features()
    assert features[STATIC_IMAGE]["shape"] == (200, 200, 3)
    assert features[GRIPPER_IMAGE]["shape"] == (84, 84, 3)
    assert features[STATE]["names"] == list(STATE_NAMES) and len(STATE_NAMES) == 15
    assert features[ENVIRONMENT_STATE]["names"][6:9] == ["red_x", "red_y", "red_z"]
    assert features[ENVIRONMENT_STATE]["names"][-1] == "pink_euler_z" and len(ENVIRONMENT_STATE_NAMES) == 24
    assert features[ACTION]["shape"] == features[ABSOLUTE_ACTION]["shape"] == (7,)
    assert STATIC_DEPTH not in features
    state_only = play_features(cameras=False, depth=True)
    assert STATIC_IMAGE not in state_only and GRIPPER_IMAGE not in state_only
    assert state_only[STATIC_DEPTH]["shape"] == (200, 200) and state_only[GRIPPER_DEPTH]["shape"] == (84, 84)
    assert not any(key.startswith("observation.") for key in (STATIC_DEPTH, GRIPPER_DEPTH))


def test_frame_task_is_the_next_task_to_complete():
    windows = [
        LanguageWindow(1, 6, "a", "do a"),
        LanguageWindow(3, 8, "b", "do b"),
        LanguageWindow(4, 6, "c", "do c"),  # same end as "a" but tighter
    ]
    assert frame_tasks(10, windows) == [
        "",
        "do a",
        "do a",
        "do a",
        "do c",
        "do c",
        "do c",
        "do b",
        "do b",
        "",
    ]
    assert frame_tasks(3, []) == ["", "", ""]


def test_state_only_dataset_round_trips(tmp_path):
    root = tmp_path / "play"
    lengths = (12, 9)
    windows = (
        [
            LanguageWindow(2, 7, "open_drawer", "open the drawer"),
            LanguageWindow(5, 11, "turn_on_led", "led on"),
        ],
        [],
    )
    with PlayDatasetWriter(root, REPO_ID, cameras=False, depth=True) as writer:
        for length, episode_windows in zip(lengths, windows, strict=True):
            for step in range(length):
                writer.add_frame(state_frame(step, depth=True))
            writer.save_episode(windows=episode_windows)
    assert (writer.num_episodes, writer.num_frames, writer.num_windows) == (2, 21, 2)
    assert writer.num_labelled_frames == 10

    dataset = LeRobotDataset(REPO_ID, root=root)
    assert dataset.fps == FPS
    assert len(dataset) == sum(lengths)
    assert STATIC_IMAGE not in dataset.meta.features
    index = 0
    for episode_index, (length, episode_windows) in enumerate(zip(lengths, windows, strict=True)):
        tasks = frame_tasks(length, episode_windows)
        for step in range(length):
            item = dataset[index]
            expected = state_frame(step, depth=True)
            for key, value in expected.items():
                np.testing.assert_array_equal(item[key].numpy(), value.astype(np.float32), err_msg=key)
            assert item["task"] == tasks[step]
            assert (item["episode_index"], item["frame_index"], item["index"]) == (episode_index, step, index)
            index += 1

    annotations = read_language_annotations(root)
    assert annotations.to_dict("records") == [
        {"window_index": 0, "episode_index": 0, "start_index": 2, "end_index": 7,
         "task_name": "open_drawer", "sentence": "open the drawer"},
        {"window_index": 1, "episode_index": 0, "start_index": 5, "end_index": 11,
         "task_name": "turn_on_led", "sentence": "led on"},
    ]  # fmt: skip
    assert no_partial_dirs(tmp_path)


def test_windows_take_global_indices_in_later_episodes(tmp_path):
    root = tmp_path / "play"
    with PlayDatasetWriter(root, REPO_ID, cameras=False) as writer:
        for length, window in ((5, None), (6, LanguageWindow(1, 4, "close_drawer", "close it"))):
            for step in range(length):
                writer.add_frame(state_frame(step))
            writer.save_episode(windows=[window] if window else [])
    row = read_language_annotations(root).iloc[0]
    assert (row.episode_index, row.start_index, row.end_index) == (1, 6, 9)
    dataset = LeRobotDataset(REPO_ID, root=root)
    assert [dataset[i]["task"] for i in range(5, 11)] == [
        "",
        "close it",
        "close it",
        "close it",
        "close it",
        "",
    ]


def test_camera_frames_are_stored_as_video(tmp_path):
    root = tmp_path / "play"
    yy, xx = np.mgrid[:200, :200]
    with PlayDatasetWriter(root, REPO_ID) as writer:
        for step in range(6):
            frame = state_frame(step)
            frame[STATIC_IMAGE] = np.stack([(xx + yy) // 2 + 10 * step] * 3, axis=-1).astype(np.uint8)
            frame[GRIPPER_IMAGE] = np.full((84, 84, 3), 20 * step + 30, np.uint8)
            writer.add_frame(frame)
        writer.save_episode()
    dataset = LeRobotDataset(REPO_ID, root=root)
    assert dataset.meta.features[STATIC_IMAGE]["info"]["video.codec"] == "h264"
    for step in range(6):
        gripper = dataset[step][GRIPPER_IMAGE].numpy()
        assert np.abs(gripper - (20 * step + 30) / 255).max() < 2 / 255


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda f: f.pop(ACTION), "missing keys \\['action'\\]"),
        (lambda f: f.update(extra=np.zeros(1)), "unexpected keys \\['extra'\\]"),
        (lambda f: f.update({STATE: np.zeros(14)}), "observation.state'\\] has shape"),
        (lambda f: f.update({ACTION: np.zeros(7, np.int64)}), "'action'\\] has dtype int64"),
        (
            lambda f: f.update({ENVIRONMENT_STATE: np.full(24, np.nan)}),
            "environment_state'\\] holds non-finite",
        ),
        (lambda f: f.update({ABSOLUTE_ACTION: [0.0] * 7}), "'absolute_action'\\] is a list"),
    ],
)
def test_bad_frames_name_the_key_and_leave_nothing(tmp_path, change, message):
    root = tmp_path / "play"
    with (
        pytest.raises((ValueError, TypeError), match=message),
        PlayDatasetWriter(root, REPO_ID, cameras=False) as writer,
    ):
        writer.add_frame(state_frame(0))
        frame = state_frame(1)
        change(frame)
        writer.add_frame(frame)
    assert list(tmp_path.iterdir()) == []


def test_images_must_be_uint8_of_the_camera_shape(tmp_path):
    frame = state_frame(0)
    frame[GRIPPER_IMAGE] = np.zeros((84, 84, 3), np.uint8)
    frame[STATIC_IMAGE] = np.zeros((200, 200, 3), np.float32)
    with (
        pytest.raises(ValueError, match="static'\\] has dtype float32, expected uint8"),
        PlayDatasetWriter(tmp_path / "play", REPO_ID) as writer,
    ):
        writer.add_frame(frame)
    frame[STATIC_IMAGE] = np.zeros((3, 200, 200), np.uint8)
    with (
        pytest.raises(ValueError, match="static'\\] has shape \\(3, 200, 200\\)"),
        PlayDatasetWriter(tmp_path / "play", REPO_ID) as writer,
    ):
        writer.add_frame(frame)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    "window",
    [LanguageWindow(2, 5, "a", "do a"), LanguageWindow(3, 1, "a", "do a"), LanguageWindow(0, 1, "a", "")],
)
def test_bad_windows_are_refused(tmp_path, window):
    with (
        pytest.raises(ValueError, match="LanguageWindow"),
        PlayDatasetWriter(tmp_path / "play", REPO_ID, cameras=False) as writer,
    ):
        for step in range(5):
            writer.add_frame(state_frame(step))
        writer.save_episode(windows=[window])
    assert list(tmp_path.iterdir()) == []


def test_an_exception_in_the_block_discards_everything(tmp_path):
    root = tmp_path / "play"
    with pytest.raises(KeyboardInterrupt), PlayDatasetWriter(root, REPO_ID, cameras=False) as writer:
        writer.add_frame(state_frame(0))
        writer.save_episode()
        raise KeyboardInterrupt
    assert list(tmp_path.iterdir()) == []


WRITE_THEN_WAIT = """
import sys, time
import numpy as np
from gym_calvin.data.dataset import ABSOLUTE_ACTION, ACTION, ENVIRONMENT_STATE, STATE, PlayDatasetWriter
with PlayDatasetWriter(sys.argv[1], "test/play", cameras=False) as writer:
    writer.add_frame({STATE: np.zeros(15), ENVIRONMENT_STATE: np.zeros(24), ACTION: np.zeros(7),
                      ABSOLUTE_ACTION: np.zeros(7)})
    writer.save_episode()
    print("writing", flush=True)
    time.sleep(120)
"""


def test_sigterm_while_writing_leaves_nothing_behind(tmp_path):
    process = subprocess.Popen([sys.executable, "-c", WRITE_THEN_WAIT, str(tmp_path / "play")], stdout=subprocess.PIPE)
    assert process.stdout.readline().strip() == b"writing"
    assert any(path.name.endswith(".partial") for path in tmp_path.iterdir())
    process.send_signal(signal.SIGTERM)
    assert process.wait(timeout=60) == 128 + signal.SIGTERM
    assert list(tmp_path.iterdir()) == []


def test_unsaved_frames_or_no_episode_are_errors(tmp_path):
    with (
        pytest.raises(ValueError, match="no episode was saved"),
        PlayDatasetWriter(tmp_path / "play", REPO_ID, cameras=False),
    ):
        pass
    with (
        pytest.raises(RuntimeError, match="1 frames were added after the last save_episode"),
        PlayDatasetWriter(tmp_path / "play", REPO_ID, cameras=False) as writer,
    ):
        writer.add_frame(state_frame(0))
        writer.save_episode()
        writer.add_frame(state_frame(1))
    assert list(tmp_path.iterdir()) == []


def write_one_episode(root, length: int, overwrite: bool = False) -> None:
    with PlayDatasetWriter(root, REPO_ID, cameras=False, overwrite=overwrite) as writer:
        for step in range(length):
            writer.add_frame(state_frame(step))
        writer.save_episode()


def test_existing_data_is_never_lost(tmp_path):
    root = tmp_path / "play"
    root.mkdir()  # an empty directory is fine to fill
    write_one_episode(root, 3)
    with pytest.raises(FileExistsError, match="not empty"):
        write_one_episode(root, 4)
    assert len(LeRobotDataset(REPO_ID, root=root)) == 3

    with (
        pytest.raises(ValueError),
        PlayDatasetWriter(root, REPO_ID, cameras=False, overwrite=True) as writer,
    ):
        writer.add_frame(state_frame(0))
        writer.add_frame({})
    assert len(LeRobotDataset(REPO_ID, root=root)) == 3  # a failed overwrite keeps the old dataset

    write_one_episode(root, 4, overwrite=True)
    assert len(LeRobotDataset(REPO_ID, root=root)) == 4

    notes = tmp_path / "notes"
    notes.mkdir()
    (notes / "todo.txt").write_text("mine")
    with pytest.raises(FileExistsError, match="not a LeRobot dataset"):
        write_one_episode(notes, 2, overwrite=True)
    assert (notes / "todo.txt").read_text() == "mine"
    assert no_partial_dirs(tmp_path)


def test_reading_annotations_of_a_dataset_without_them_is_an_error(tmp_path):
    with pytest.raises(FileNotFoundError, match="language_annotations.parquet"):
        read_language_annotations(tmp_path)


WRITE_LABELLED_EPISODE = """
import sys
sys.path.insert(0, {tests!r})
from test_dataset import REPO_ID, state_frame
from gym_calvin.data.dataset import LanguageWindow, PlayDatasetWriter
with PlayDatasetWriter({root!r}, REPO_ID, cameras=False) as writer:
    for step in range(40):
        writer.add_frame(state_frame(step))
    writer.save_episode(windows=[LanguageWindow(i, i + 4, f"task_{{i}}", f"sentence {{i}}") for i in range(0, 40, 5)])
"""


def test_task_indices_do_not_depend_on_the_hash_seed(tmp_path):
    """LeRobot numbers new tasks in a set's order; the writer registers them in order of appearance."""
    tables = []
    for hash_seed in ("1", "2"):
        root = tmp_path / f"play_{hash_seed}"
        code = WRITE_LABELLED_EPISODE.format(tests=str(Path(__file__).parent), root=str(root))
        env = {**os.environ, "PYTHONHASHSEED": hash_seed}
        subprocess.run([sys.executable, "-c", code], check=True, env=env, capture_output=True)
        tables.append(LeRobotDataset(REPO_ID, root=root).meta.tasks)
    assert tables[0].equals(tables[1])
    assert list(tables[0].index) == [f"sentence {i}" for i in range(0, 40, 5)]


def test_writing_shows_no_datasets_progress_bars_and_leaves_them_as_they_were(tmp_path, capfd):
    write_one_episode(tmp_path / "play", length=12)
    assert "Map" not in capfd.readouterr().err
    assert datasets.is_progress_bar_enabled()
