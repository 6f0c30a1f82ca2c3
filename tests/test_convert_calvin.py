"""The converter (`calvin-convert`, `gym_calvin.data.cli`) on a small split written in CALVIN's exact on-disk format."""

import logging
from pathlib import Path

import numpy as np
import pytest
from lerobot.datasets import LeRobotDataset

from gym_calvin.data import cli as convert_calvin_cli
from gym_calvin.data import convert as convert_calvin
from gym_calvin.data.dataset import (
    ABSOLUTE_ACTION,
    ACTION,
    ENVIRONMENT_STATE,
    GRIPPER_DEPTH,
    GRIPPER_IMAGE,
    STATE,
    STATIC_DEPTH,
    STATIC_IMAGE,
    read_language_annotations,
)
from gym_calvin.sim.action_modes import ACTION_MODES
from gym_calvin.sim.assets import block_order
from gym_calvin.sim.state import BLOCK_COLORS

REPO_ID = "test/calvin"
COLOR_CODE = {"red": 100.0, "blue": 200.0, "pink": 300.0}  # marks which block a pose belongs to
# Stored unsorted like a hand-edited file; gaps between the segments as in CALVIN.
SEGMENTS = [(20, 29), (3, 14), (40, 47)]
SCENE_INFO = {"calvin_scene_A": [0, 17], "calvin_scene_C": [18, 35], "calvin_scene_D": [36, 60]}
# Overlapping windows (start, end, task, sentence): a tie on the end, one window spanning others.
WINDOWS = [
    (4, 10, "open_drawer", "pull the drawer open"),
    (6, 12, "turn_on_led", "press the button"),
    (8, 10, "move_slider_left", "slide the door left"),
    (3, 14, "lift_red_block_table", "pick up the red block"),
    (22, 27, "push_pink_block_left", "shove the pink block left"),
    (25, 29, "rotate_blue_block_right", "turn the blue block right"),
]
IMAGE_TOLERANCE = 3 / 255  # mean absolute error allowed after H.264 at CRF 18


def calvin_image(frame_id: int, height: int, width: int) -> np.ndarray:
    """A smooth image whose colour shifts from frame to frame, so frame order shows."""
    yy, xx = np.mgrid[:height, :width]
    channels = [(xx + yy) // 4 + (frame_id * 11 + 40 * c) % 120 for c in range(3)]
    return np.stack(channels, axis=-1).astype(np.uint8)


def scene_of(frame_id: int) -> str:
    return next(name[-1] for name, (first, last) in SCENE_INFO.items() if first <= frame_id <= last)


def calvin_frame(frame_id: int, scene: str, dtype) -> dict[str, np.ndarray]:
    blocks = [COLOR_CODE[color] + np.arange(6) + frame_id / 1000 for color in block_order(scene)]
    return {
        "actions": (frame_id + np.arange(7) / 10).astype(dtype),
        "rel_actions": (-frame_id + np.arange(7) / 10).astype(dtype),
        "robot_obs": (frame_id * 2 + np.arange(15) / 100).astype(dtype),
        "scene_obs": np.concatenate([frame_id / 100 + np.arange(6), *blocks]).astype(dtype),
        "rgb_static": calvin_image(frame_id, 200, 200),
        "rgb_gripper": calvin_image(frame_id + 5, 84, 84),
        "rgb_tactile": np.zeros((160, 120, 6), np.uint8),
        "depth_static": np.full((200, 200), 1.5 + frame_id / 100, np.float32),
        "depth_gripper": np.linspace(0, 1, 84 * 84, dtype=np.float32).reshape(84, 84) + frame_id,
        "depth_tactile": np.zeros((160, 120, 2), np.float32),
    }


def write_calvin_split(split_dir: Path, scene_info: dict | None = SCENE_INFO, scene: str | None = None) -> Path:
    """A CALVIN split; frames of the first segment in float64, the others in float32."""
    split_dir.mkdir(parents=True)
    for k, (start, end) in enumerate(SEGMENTS):
        for frame_id in range(start, end + 1):
            frame = calvin_frame(frame_id, scene or scene_of(frame_id), np.float64 if k == 0 else np.float32)
            np.savez_compressed(convert_calvin.frame_path(split_dir, frame_id), **frame)
    np.save(split_dir / "ep_start_end_ids.npy", np.array(SEGMENTS))
    np.save(split_dir / "ep_lens.npy", np.array([end - start + 1 for start, end in SEGMENTS]))
    if scene_info is not None:
        np.save(split_dir / "scene_info.npy", scene_info)
    (split_dir / "lang_annotations").mkdir()
    annotations = {
        "language": {
            "ann": [w[3] for w in WINDOWS],
            "task": [w[2] for w in WINDOWS],
            "emb": np.zeros((len(WINDOWS), 1, 384), np.float32),
        },
        "info": {"episodes": [], "indx": [(w[0], w[1]) for w in WINDOWS]},
    }
    np.save(split_dir / "lang_annotations" / "auto_lang_ann.npy", annotations)
    (split_dir / "statistics.yaml").write_text("robot_obs:\n  mean: [0.0]\n  std: [1.0]\n")
    return split_dir


def expected_task(frame_id: int) -> str:
    """The documented rule: of the windows covering the frame, the first to end, then the tightest."""
    covering = [w for w in WINDOWS if w[0] <= frame_id <= w[1]]
    if not covering:
        return ""
    return min(covering, key=lambda w: (w[1], -w[0]))[3]


def calvin_ids(num_segments: int = len(SEGMENTS)) -> list[int]:
    """CALVIN frame ids in the order the dataset holds them (segments sorted by start)."""
    return [i for start, end in sorted(SEGMENTS)[:num_segments] for i in range(start, end + 1)]


def no_partial_dirs(parent: Path) -> bool:
    return not any(path.name.endswith(".partial") for path in parent.iterdir())


@pytest.fixture(scope="module")
def split(tmp_path_factory) -> Path:
    return write_calvin_split(tmp_path_factory.mktemp("calvin") / "training")


@pytest.fixture(scope="module")
def converted(split, tmp_path_factory):
    root = tmp_path_factory.mktemp("out") / "calvin_lerobot"
    summary = convert_calvin.convert(split, root, REPO_ID, depth=True)
    return root, summary


def test_every_frame_round_trips(split, converted):
    root, _ = converted
    dataset = LeRobotDataset(REPO_ID, root=root)
    ids = calvin_ids()
    assert len(dataset) == len(ids)
    for index, frame_id in enumerate(ids):
        item = dataset[index]
        with np.load(convert_calvin.frame_path(split, frame_id)) as source:
            np.testing.assert_array_equal(item[STATE].numpy(), source["robot_obs"].astype(np.float32))
            np.testing.assert_array_equal(item[ACTION].numpy(), source["rel_actions"].astype(np.float32))
            np.testing.assert_array_equal(item[ABSOLUTE_ACTION].numpy(), source["actions"].astype(np.float32))
            np.testing.assert_array_equal(item[STATIC_DEPTH].numpy(), source["depth_static"])
            np.testing.assert_array_equal(item[GRIPPER_DEPTH].numpy(), source["depth_gripper"])
            scene_obs = source["scene_obs"].astype(np.float32)
            for key, image in ((STATIC_IMAGE, source["rgb_static"]), (GRIPPER_IMAGE, source["rgb_gripper"])):
                decoded = item[key].numpy().transpose(1, 2, 0)
                assert np.abs(decoded - image / 255).mean() < IMAGE_TOLERANCE, (key, frame_id)
        environment_state = item[ENVIRONMENT_STATE].numpy()
        np.testing.assert_array_equal(environment_state[:6], scene_obs[:6])
        for k, color in enumerate(BLOCK_COLORS):
            expected = (COLOR_CODE[color] + np.arange(6) + frame_id / 1000).astype(np.float32)
            np.testing.assert_allclose(environment_state[6 + 6 * k : 12 + 6 * k], expected, rtol=1e-6)
        assert item["task"] == expected_task(frame_id)


def test_one_episode_per_segment(converted):
    root, summary = converted
    dataset = LeRobotDataset(REPO_ID, root=root)
    episodes = dataset.meta.episodes
    first = 0
    for episode_index, (start, end) in enumerate(sorted(SEGMENTS)):
        length = end - start + 1
        assert episodes[episode_index]["dataset_from_index"] == first
        assert episodes[episode_index]["dataset_to_index"] == first + length
        assert dataset[first]["frame_index"] == 0
        assert dataset[first + length - 1]["episode_index"] == episode_index
        first += length
    assert summary.episodes == len(SEGMENTS)
    assert summary.frames == len(calvin_ids())
    assert summary.windows == len(WINDOWS)
    assert summary.labelled_frames == sum(1 for i in calvin_ids() if expected_task(i))
    assert summary.frames_per_scene == {scene_of(s): e - s + 1 for s, e in SEGMENTS}


def test_side_file_keeps_every_window_in_dataset_indices(converted):
    root, _ = converted
    annotations = read_language_annotations(root)
    dataset_index = {frame_id: index for index, frame_id in enumerate(calvin_ids())}
    rows = {(row.task_name, row.sentence): row for row in annotations.itertuples()}
    assert len(rows) == len(WINDOWS)
    assert list(annotations["window_index"]) == list(range(len(WINDOWS)))
    for start, end, task, sentence in WINDOWS:
        row = rows[(task, sentence)]
        assert (row.start_index, row.end_index) == (dataset_index[start], dataset_index[end])
        segment = next(k for k, (s, e) in enumerate(sorted(SEGMENTS)) if s <= start <= e)
        assert row.episode_index == segment


def test_split_without_scene_info_is_env_d_and_cli_limits_episodes(tmp_path):
    split = write_calvin_split(tmp_path / "validation", scene_info=None, scene="D")
    root = tmp_path / "out"
    convert_calvin_cli.main(
        ["--input", str(split), "--output-root", str(root), "--repo-id", REPO_ID, "--max-episodes", "1"]
    )
    dataset = LeRobotDataset(REPO_ID, root=root)
    ids = calvin_ids(num_segments=1)
    assert len(dataset) == len(ids)
    assert dataset.meta.total_episodes == 1
    assert STATIC_DEPTH not in dataset.meta.features
    for index, frame_id in enumerate(ids):
        with np.load(convert_calvin.frame_path(split, frame_id)) as source:
            expected = source["scene_obs"].astype(np.float32)
        np.testing.assert_array_equal(dataset[index][ENVIRONMENT_STATE].numpy(), expected)
    annotations = read_language_annotations(root)
    assert sorted(annotations["task_name"]) == sorted(w[2] for w in WINDOWS if w[1] <= sorted(SEGMENTS)[0][1])


def test_converting_videos_shows_our_progress_bar_and_no_encoder_statistics(tmp_path, capfd):
    split = write_calvin_split(tmp_path / "validation", scene_info=None, scene="D")
    convert_calvin_cli.main(["--input", str(split), "--output-root", str(tmp_path / "out"), "--repo-id", REPO_ID])
    captured = capfd.readouterr()
    assert "converting CALVIN" in captured.err
    assert "libx264" not in captured.err + captured.out


def test_scene_flag_overrides_scene_info(tmp_path):
    split = write_calvin_split(tmp_path / "training", scene_info={"calvin_scene_A": [0, 60]}, scene="C")
    root = tmp_path / "out"
    convert_calvin.convert(split, root, REPO_ID, max_episodes=1, scene="C")
    item = LeRobotDataset(REPO_ID, root=root)[0]
    red = item[ENVIRONMENT_STATE].numpy()[6:12]
    np.testing.assert_allclose(red, COLOR_CODE["red"] + np.arange(6) + sorted(SEGMENTS)[0][0] / 1000, rtol=1e-6)


def scene_warnings(caplog) -> list[str]:
    messages = [record.getMessage() for record in caplog.records if record.levelno == logging.WARNING]
    return [message for message in messages if "scene_info.npy" in message]


def test_scene_flag_disagreeing_with_scene_info_is_warned_once_and_wins(tmp_path, caplog):
    split = write_calvin_split(tmp_path / "mine" / "training", scene_info={"calvin_scene_A": [0, 60]}, scene="D")
    root = tmp_path / "out"
    with caplog.at_level(logging.WARNING):
        args = ["--input", str(split), "--output-root", str(root), "--repo-id", REPO_ID, "--max-episodes", "1"]
        convert_calvin_cli.main([*args, "--scene", "D"])
    [warning] = scene_warnings(caplog)
    assert "scene_info.npy names scene A but --scene is D" in warning
    assert "A: pink, blue, red; D: red, blue, pink" in warning and "Converting as scene D" in warning
    red = LeRobotDataset(REPO_ID, root=root)[0][ENVIRONMENT_STATE].numpy()[6:12]
    np.testing.assert_allclose(red, COLOR_CODE["red"] + np.arange(6) + sorted(SEGMENTS)[0][0] / 1000, rtol=1e-6)


def test_task_d_d_split_whose_scene_info_names_a_is_warned_once(tmp_path, caplog):
    split = write_calvin_split(tmp_path / "task_D_D" / "training", scene_info={"calvin_scene_A": [0, 60]}, scene="D")
    with caplog.at_level(logging.WARNING):
        convert_calvin.convert(split, tmp_path / "out", REPO_ID, max_episodes=1)
    [warning] = scene_warnings(caplog)
    assert "scene_info.npy names scene A but task_D_D/training holds scene D" in warning
    assert "--scene overrides it" in warning


@pytest.mark.parametrize(
    ("folders", "scene_info", "scene"),
    [
        (("task_D_D", "training"), {"calvin_scene_D": [0, 60]}, None),
        (("task_D_D", "training"), {"calvin_scene_D": [0, 60]}, "D"),
        (("task_ABCD_D", "training"), SCENE_INFO, None),
        (("task_ABC_D", "validation"), {"calvin_scene_D": [0, 60]}, None),
        (("task_ABC_D", "validation"), None, None),
    ],
)
def test_no_warning_where_scene_info_agrees(tmp_path, caplog, folders, scene_info, scene):
    split = write_calvin_split(tmp_path.joinpath(*folders), scene_info=scene_info, scene=scene)
    with caplog.at_level(logging.WARNING):
        convert_calvin.convert(split, tmp_path / "out", REPO_ID, max_episodes=1, scene=scene)
    assert scene_warnings(caplog) == []


@pytest.mark.parametrize(
    ("folders", "scenes"),
    [
        (("task_D_D", "training"), {"D"}),
        (("task_ABC_D", "training"), {"A", "B", "C"}),
        (("task_ABCD_D", "validation"), {"D"}),
        (("calvin_debug_dataset", "training"), {"D"}),
        (("calvin_debug_dataset", "validation"), {"D"}),
        (("task_D_D", "extra"), None),
        (("downloads", "training"), None),
    ],
)
def test_the_scenes_a_split_name_allows(tmp_path, folders, scenes):
    allowed = convert_calvin.scenes_of_split_name(tmp_path.joinpath(*folders))
    assert allowed == (None if scenes is None else frozenset(scenes))


def _remove_frame(split: Path) -> str:
    path = convert_calvin.frame_path(split, 25)
    path.unlink()
    return path.name


def _truncate_frame(split: Path) -> str:
    path = convert_calvin.frame_path(split, 42)
    path.write_bytes(path.read_bytes()[:1000])
    return path.name


def _wrong_shape(split: Path) -> str:
    path = convert_calvin.frame_path(split, 44)
    frame = dict(np.load(path))
    frame["robot_obs"] = frame["robot_obs"][:14]
    np.savez_compressed(path, **frame)
    return "robot_obs"


def _nan_in_a_frame(split: Path) -> str:
    path = convert_calvin.frame_path(split, 46)
    frame = dict(np.load(path))
    frame["scene_obs"][3] = np.nan
    np.savez_compressed(path, **frame)
    return f"{path.name}: key 'scene_obs' contains NaN"


def _remove_annotations(split: Path) -> str:
    (split / "lang_annotations" / "auto_lang_ann.npy").unlink()
    return "auto_lang_ann.npy"


def _window_across_segments(split: Path) -> str:
    path = split / "lang_annotations" / "auto_lang_ann.npy"
    annotations = np.load(path, allow_pickle=True).item()
    annotations["info"]["indx"][0] = (10, 22)
    np.save(path, annotations)
    return "does not lie within one segment"


def _remove_segments(split: Path) -> str:
    (split / "ep_start_end_ids.npy").unlink()
    return "ep_start_end_ids.npy"


@pytest.mark.parametrize(
    "corrupt",
    [
        _remove_frame,
        _truncate_frame,
        _wrong_shape,
        _nan_in_a_frame,
        _remove_annotations,
        _window_across_segments,
        _remove_segments,
    ],
)
def test_bad_input_names_the_problem_and_leaves_no_output(tmp_path, corrupt):
    split = write_calvin_split(tmp_path / "training")
    expected_message = corrupt(split)
    out = tmp_path / "out"
    out.mkdir()
    with pytest.raises((ValueError, FileNotFoundError), match=expected_message):
        convert_calvin.convert(split, out / "dataset", REPO_ID)
    assert list(out.iterdir()) == []


def test_cli_reports_bad_input_as_an_error(tmp_path):
    split = write_calvin_split(tmp_path / "training")
    _remove_annotations(split)
    with pytest.raises(SystemExit, match="auto_lang_ann.npy"):
        convert_calvin_cli.main(["--input", str(split), "--output-root", str(tmp_path / "out"), "--repo-id", REPO_ID])
    assert not (tmp_path / "out").exists()


def test_existing_output_is_replaced_only_with_overwrite(split, converted, tmp_path):
    user_dir = tmp_path / "mine"
    user_dir.mkdir()
    (user_dir / "notes.txt").write_text("keep me")
    with pytest.raises(FileExistsError, match="not empty"):
        convert_calvin.convert(split, user_dir, REPO_ID, max_episodes=1)
    with pytest.raises(FileExistsError, match="not a LeRobot dataset"):
        convert_calvin.convert(split, user_dir, REPO_ID, max_episodes=1, overwrite=True)
    assert (user_dir / "notes.txt").read_text() == "keep me"

    root = tmp_path / "dataset"
    convert_calvin.convert(split, root, REPO_ID, max_episodes=1)
    with pytest.raises(FileExistsError):
        convert_calvin.convert(split, root, REPO_ID, max_episodes=2)
    assert LeRobotDataset(REPO_ID, root=root).meta.total_episodes == 1
    convert_calvin.convert(split, root, REPO_ID, max_episodes=2, overwrite=True)
    assert LeRobotDataset(REPO_ID, root=root).meta.total_episodes == 2
    assert no_partial_dirs(tmp_path)


def test_cli_writes_calvins_absolute_actions_as_rotation_vectors(tmp_path):
    split = write_calvin_split(tmp_path / "validation", scene_info=None, scene="D")
    root = tmp_path / "out"
    args = ["--input", str(split), "--output-root", str(root), "--repo-id", REPO_ID, "--max-episodes", "1"]
    convert_calvin_cli.main([*args, "--action-mode", "absolute_rotvec"])
    dataset = LeRobotDataset(REPO_ID, root=root)
    assert dataset.meta.features[ACTION]["names"] == list(ACTION_MODES["absolute_rotvec"].names)
    for index, frame_id in enumerate(calvin_ids(num_segments=1)):
        with np.load(convert_calvin.frame_path(split, frame_id)) as source:
            actions = source["actions"].astype(np.float32)
        np.testing.assert_allclose(
            dataset[index][ACTION].numpy(), ACTION_MODES["absolute_rotvec"].from_absolute(actions), atol=1e-6
        )
        np.testing.assert_array_equal(dataset[index][ABSOLUTE_ACTION].numpy(), actions)
