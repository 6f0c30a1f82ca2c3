"""The community's CALVIN LeRobotDatasets, as published: written from a split recorded in our env,
converted with LeRobot's own v2.1 -> v3.0 script where they are v2.1, read by MDT under its keys,
trained on with `python -m lerobot_mdt.train` (and ACT with stock `lerobot-train`), and evaluated
with `lerobot-eval --env.type=calvin` and CALVIN's table."""

from __future__ import annotations

import json
import logging
import pickle
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from hub_fixtures import LAYOUT_RUNS, TRAINING_WINDOWS, VALIDATION_WINDOWS, npz_frame, record_split
from lerobot.configs import FeatureType, PolicyFeature
from lerobot.datasets import LeRobotDataset
from lerobot.datasets.factory import resolve_delta_timestamps
from policy_helpers import tiny_policy_args

from gym_calvin.data.hub_layouts import HUB_LAYOUTS, convert_to_v30, write_layout
from gym_calvin.state_layouts import collision_code_state
from lerobot_mdt import MDTConfig
from lerobot_mdt.camera_frames import ParquetCameraFrames
from lerobot_mdt.config_errors import ConfigError
from lerobot_mdt.dataset_keys import read_plan, with_read_keys
from lerobot_mdt.goal_cache import episode_frame_chunks
from lerobot_mdt.in_memory import InMemoryStateDataset
from lerobot_mdt.labelled_share import LabelledShareDataset
from lerobot_mdt.train import mdt_read_dataset

BIN = Path(sys.executable).parent
VIDEO_TOLERANCE = 6.0  # mean absolute pixel difference (0-255) allowed after H.264 at CRF 18


@pytest.fixture(scope="module")
def splits(tmp_path_factory) -> tuple[Path, Path]:
    base = tmp_path_factory.mktemp("calvin_split")
    return record_split(base / "training", TRAINING_WINDOWS), record_split(base / "validation", VALIDATION_WINDOWS, 1)


@pytest.fixture(scope="module")
def published(splits, tmp_path_factory) -> dict[str, Path]:
    """Each layout as its publisher wrote it (fywang with its validation windows after the training ones)."""
    base = tmp_path_factory.mktemp("published")
    roots = {}
    for layout in HUB_LAYOUTS:
        inputs = list(splits) if layout == "fywang" else [splits[0]]
        write_layout(inputs, base / layout, f"hub/{layout}", layout)
        roots[layout] = base / layout
    return roots


@pytest.fixture(scope="module")
def converted(published, tmp_path_factory) -> dict[str, Path]:
    """Each layout as a user has it after the README's first step (v2.1 ones converted to v3.0)."""
    base = tmp_path_factory.mktemp("converted")
    roots = {}
    for layout, root in published.items():
        copy = base / layout
        subprocess.run(["cp", "-r", str(root), str(copy)], check=True)
        if HUB_LAYOUTS[layout].version == "v2.1":
            convert_to_v30(copy, f"hub/{layout}")  # the README's first step, as a user runs it
        roots[layout] = copy
    return roots


def expected_episodes(layout: str) -> list[tuple[str, range, str]]:
    """(split, CALVIN frame ids, sentence) of each published episode."""
    end = 1 if HUB_LAYOUTS[layout].window_end_inclusive else 0
    splits = [("training", TRAINING_WINDOWS)] + ([("validation", VALIDATION_WINDOWS)] if layout == "fywang" else [])
    return [(split, range(s, e + end), sentence) for split, windows in splits for s, e, _, sentence in windows]


@pytest.mark.parametrize("layout", sorted(HUB_LAYOUTS))
def test_each_layout_is_written_with_the_published_format_keys_dtypes_and_fps(published, layout):
    spec = HUB_LAYOUTS[layout]
    info = json.loads((published[layout] / "meta" / "info.json").read_text())
    assert info["codebase_version"] == spec.version and info["fps"] == spec.fps
    features = info["features"]
    static, gripper = spec.cameras
    camera_dtype = "image" if spec.version == "v2.1" else "video"
    assert features[static]["dtype"] == features[gripper]["dtype"] == camera_dtype
    assert features[static]["names"] == ["height", "width", "channels"]
    assert tuple(features[static]["shape"]) == ((3, 200, 200) if spec.channels_first_shapes else (200, 200, 3))
    assert tuple(features[gripper]["shape"]) == ((3, 84, 84) if spec.channels_first_shapes else (84, 84, 3))
    assert features[spec.state_key]["shape"] == [8 if layout == "collision_code" else 15]
    assert features[spec.state_key]["dtype"] == spec.float_dtype
    assert [key for key, _ in spec.actions] == [key for key in features if key.startswith(("action", "rel_actions"))]
    assert info["total_episodes"] == len(expected_episodes(layout))
    assert info["total_frames"] == sum(len(frames) for _, frames, _ in expected_episodes(layout))


@pytest.mark.parametrize("layout", sorted(HUB_LAYOUTS))
def test_every_frame_reads_back_as_recorded_after_lerobots_conversion(splits, converted, layout):
    spec = HUB_LAYOUTS[layout]
    dataset = LeRobotDataset(f"hub/{layout}", root=converted[layout])
    split_dirs = {"training": splits[0], "validation": splits[1]}
    episodes = expected_episodes(layout)
    assert dataset.meta.info.codebase_version == "v3.0" and dataset.num_episodes == len(episodes)
    position = 0
    for episode, (split, frame_ids, sentence) in enumerate(episodes):
        assert dataset.meta.episodes[episode]["length"] == len(frame_ids)
        for frame_id in frame_ids:
            item, recorded = dataset[position], npz_frame(split_dirs[split], frame_id)
            position += 1
            assert item["task"] == sentence and int(item["episode_index"]) == episode
            for key, source in zip(spec.cameras, ("rgb_static", "rgb_gripper"), strict=True):
                pixels = (item[key].permute(1, 2, 0).numpy() * 255).round()
                difference = np.abs(pixels - recorded[source]).mean()
                assert difference <= (0 if spec.version == "v2.1" else VIDEO_TOLERANCE), (key, frame_id, difference)
            state = recorded["robot_obs"] if spec.state is None else spec.state(recorded["robot_obs"])
            np.testing.assert_allclose(item[spec.state_key].numpy(), state, rtol=1e-6, atol=1e-6)
            for key, source in spec.actions:
                np.testing.assert_allclose(item[key].numpy(), recorded[source], rtol=1e-6, atol=1e-6)
            if spec.environment_state_key:
                np.testing.assert_allclose(item[spec.environment_state_key].numpy(), recorded["scene_obs"], atol=1e-6)
    assert position == dataset.num_frames


def test_collision_code_state_is_the_8_value_formula(splits, converted):
    item = LeRobotDataset("hub/collision_code", root=converted["collision_code"])[0]
    robot_obs = npz_frame(splits[0], 0)["robot_obs"]
    np.testing.assert_allclose(item["observation.state"].numpy(), np.r_[robot_obs[:6], 0.0, robot_obs[6]], atol=1e-6)
    np.testing.assert_allclose(collision_code_state(robot_obs), np.r_[robot_obs[:6], 0.0, robot_obs[6]])


def mdt_config(**overrides) -> MDTConfig:
    return MDTConfig(preset="cpu_image", clip_pretrained="random", device="cpu", **overrides)


def read_dataset(root: Path, layout: str, config: MDTConfig):
    """The dataset as lerobot-train builds it for this policy, then as MDT reads it."""
    from lerobot.datasets import LeRobotDatasetMetadata

    meta = LeRobotDatasetMetadata(f"hub/{layout}", root=root)
    dataset = LeRobotDataset(f"hub/{layout}", root=root, delta_timestamps=resolve_delta_timestamps(config, meta))
    return with_read_keys(dataset, config)


def test_mdts_chunk_is_the_next_ten_frames_although_the_dataset_says_10_fps(splits, converted, caplog):
    config = mdt_config()
    with caplog.at_level(logging.WARNING):
        dataset = read_dataset(converted["fywang"], "fywang", config)
    assert any("fps=10" in r.message and "next 10 frames" in r.message for r in caplog.records)
    # The first episode is window 0: CALVIN frames 0..18 (the last frame dropped); position 3 is frame 3.
    item = dataset[3]
    recorded = np.stack([npz_frame(splits[0], f)["rel_actions"] for f in range(3, 13)])
    np.testing.assert_allclose(item["action"].numpy(), recorded, rtol=1e-6, atol=1e-6)
    assert not item["action_is_pad"].any()
    last = dataset[15]  # frame 15 of an episode of 19: four frames, then padding repeating the last
    assert last["action_is_pad"].tolist() == [False] * 4 + [True] * 6
    # Camera shapes written channels first under HWC names are read as the frames are.
    assert dataset.meta.features["observation.images.top"]["shape"] == (200, 200, 3)
    assert tuple(last["observation.images.top"].shape) == (3, 200, 200)


def test_a_30_fps_calvin_dataset_gets_no_fps_warning(converted, caplog):
    with caplog.at_level(logging.WARNING):
        read_dataset(converted["traly"], "traly", mdt_config())
    assert not [r for r in caplog.records if "fps" in r.message]


def test_traly_mdt_learns_the_relative_actions_by_default_and_the_absolute_ones_on_request(splits, converted):
    relative = read_dataset(converted["traly"], "traly", mdt_config())
    chunk = np.stack([npz_frame(splits[0], f)["rel_actions"] for f in range(0, 10)])
    np.testing.assert_allclose(relative[0]["action"].numpy(), chunk, rtol=1e-6, atol=1e-6)
    assert "action.relative" not in relative[0] and set(relative.meta.features) >= {"action"}
    assert "action.relative" not in relative.meta.features
    stored = LeRobotDataset("hub/traly", root=converted["traly"]).meta.stats["action.relative"]
    np.testing.assert_array_equal(relative.meta.stats["action"]["min"], stored["min"])

    absolute = read_dataset(converted["traly"], "traly", mdt_config(action_key="action"))
    chunk = np.stack([npz_frame(splits[0], f)["actions"] for f in range(0, 10)])
    np.testing.assert_allclose(absolute[0]["action"].numpy(), chunk, rtol=1e-6, atol=1e-6)
    assert "action.relative" not in absolute.meta.features and "action.relative" not in absolute[0]


def test_openpi_keys_are_read_under_lerobots_through_dataset_keys(splits, converted):
    keys = json.loads(LAYOUT_RUNS["openpi"][0][0].split("=", 1)[1])
    dataset = read_dataset(converted["openpi"], "openpi", mdt_config(dataset_keys=keys))
    item = dataset[0]
    assert {"observation.images.top", "observation.images.wrist", "observation.state", "action"} <= set(item)
    assert not {"image", "state", "rel_actions"} & set(item) and item["action"].shape == (10, 7)
    assert dataset.meta.camera_keys == ["observation.images.top", "observation.images.wrist"]
    np.testing.assert_allclose(item["observation.state"].numpy(), npz_frame(splits[0], 0)["robot_obs"], atol=1e-6)


def test_overlapping_windows_are_separate_samples_with_their_own_sentences(converted):
    dataset = LabelledShareDataset(read_dataset(converted["traly"], "traly", mdt_config()), 1.0)
    assert dataset.num_samples == sum(e - s + 1 for s, e, _, _ in TRAINING_WINDOWS)
    # CALVIN frame 15 is in windows 0 and 1: two episodes, two sentences.
    sentences = {
        dataset.window_sentence[w]
        for w, f in zip(dataset.sample_window, dataset.sample_frame, strict=True)
        if f in (15, 25)
    }
    assert sentences == {"pull the drawer open", "press the button"}


def test_fywangs_validation_windows_stay_out_when_only_the_training_episodes_are_selected(converted):
    dataset = LeRobotDataset("hub/fywang", root=converted["fywang"], episodes=list(range(len(TRAINING_WINDOWS))))
    shared = LabelledShareDataset(with_read_keys(dataset, mdt_config()), 1.0)
    assert shared.num_windows == len(TRAINING_WINDOWS)
    torch.manual_seed(0)
    episodes = {int(shared[position]["episode_index"]) for position in range(len(shared))}
    assert episodes <= set(range(len(TRAINING_WINDOWS)))


def test_image_cameras_in_parquet_serve_goal_frames_and_the_goal_cache(converted):
    dataset = LeRobotDataset("hub/fywang", root=converted["fywang"])
    frames = ParquetCameraFrames(dataset.meta, "observation.images.top")(np.array([0, 7, 20]))
    for row, index in enumerate((0, 7, 20)):
        expected = (dataset[index]["observation.images.top"] * 255).round().to(torch.uint8)
        assert torch.equal(frames[row], expected)
    begins = [begin for begin, _ in episode_frame_chunks(dataset.meta, "observation.images.wrist", 16)]
    assert begins == list(range(0, dataset.num_frames, 16))


def test_the_wrapped_training_dataset_pickles_for_loader_workers(converted):
    config = mdt_config()
    dataset = read_dataset(converted["traly"], "traly", config)
    copy = pickle.loads(pickle.dumps(dataset))
    for key in ("action", "action_is_pad", "observation.images.top"):
        assert torch.equal(copy[5][key], dataset[5][key])
    assert copy.meta.features == dataset.meta.features


def test_a_camera_free_dataset_is_read_under_mdts_keys_in_memory_too(tmp_path):
    features = {
        "observation.state": {"dtype": "float32", "shape": (3,), "names": None},
        "action": {"dtype": "float32", "shape": (2,), "names": None},
        "action.relative": {"dtype": "float32", "shape": (2,), "names": None},
    }
    written = LeRobotDataset.create("hub/states", fps=30, features=features, root=tmp_path / "states")
    for frame in range(12):
        values = {"observation.state": np.full(3, frame, np.float32), "action": np.full(2, frame, np.float32)}
        written.add_frame({**values, "action.relative": np.full(2, -frame, np.float32), "task": "push it"})
    written.save_episode()
    written.finalize()
    config = MDTConfig(preset="cpu", device="cpu")
    dataset = LeRobotDataset(
        "hub/states", root=tmp_path / "states", delta_timestamps={"action": [i / 30 for i in range(10)]}
    )
    read = mdt_read_dataset(dataset, config)
    assert isinstance(read.dataset, InMemoryStateDataset)
    item = read[4]
    np.testing.assert_array_equal(item["action"][:, 0].numpy(), -np.minimum(np.arange(4, 14), 11))
    assert item["action_is_pad"].tolist() == [False] * 8 + [True] * 2
    assert "action.relative" not in item and "action.relative_is_pad" not in item
    assert "action.relative" not in read.meta.features


def test_action_key_and_dataset_keys_naming_two_actions_are_refused():
    features = {key: {"dtype": "float32", "shape": (7,)} for key in ("action", "action.relative", "rel_actions")}
    with pytest.raises(ConfigError, match="name two actions"):
        read_plan(features, "action", {"action.relative": "action"})
    with pytest.raises(ConfigError, match=r"maps several keys to \['action'\]"):
        read_plan(features, None, {"action.relative": "action", "rel_actions": "action"})
    plan = read_plan(features, "action.relative", {"action.relative": "action"})
    assert plan.renamed == {"action.relative": "action"} and plan.dropped == {"action"}


def test_plain_lerobot_train_on_action_relative_names_mdts_trainer():
    config = mdt_config()
    config.input_features = {"observation.images.top": PolicyFeature(FeatureType.VISUAL, (3, 200, 200))}
    config.output_features = {
        "action": PolicyFeature(FeatureType.ACTION, (7,)),
        "action.relative": PolicyFeature(FeatureType.ACTION, (7,)),
    }
    with pytest.raises(ValueError, match=r"python -m lerobot_mdt.train.*--policy.action_key=action"):
        config.validate_features()
    config.action_key = "action"
    config.validate_features()


def test_dataset_keys_and_action_key_that_the_dataset_lacks_are_named(converted):
    with pytest.raises(ConfigError, match=r"'stat'.*which the dataset lacks"):
        read_dataset(converted["openpi"], "openpi", mdt_config(dataset_keys={"stat": "observation.state"}))
    with pytest.raises(ConfigError, match=r"action_key='actions' is not a feature"):
        read_dataset(converted["traly"], "traly", mdt_config(action_key="actions"))


def test_writing_a_layout_is_all_or_nothing(splits, tmp_path):
    root = tmp_path / "out"
    write_layout([splits[0]], root, "hub/traly", "traly")
    with pytest.raises(FileExistsError, match="overwrite"):
        write_layout([splits[0]], root, "hub/traly", "traly")
    broken = tmp_path / "broken"
    subprocess.run(["cp", "-r", str(splits[0]), str(broken)], check=True)
    (broken / "episode_0000030.npz").unlink()
    with pytest.raises(FileNotFoundError, match="episode_0000030.npz"):
        write_layout([broken], tmp_path / "never", "hub/x", "fywang")
    assert not (tmp_path / "never").exists() and not list(tmp_path.glob(".never.*"))
    with pytest.raises(ValueError, match="Unknown layout 'pi0'"):
        write_layout([splits[0]], tmp_path / "never", "hub/x", "pi0")


def run(command: list[str], cwd: Path) -> str:
    out = subprocess.run(command, cwd=cwd, capture_output=True, text=True, timeout=900)
    assert out.returncode == 0, (out.stdout + out.stderr)[-4000:]
    return out.stdout + out.stderr


def evaluate_and_print_table(checkpoint: Path, rename_map: dict, env_flags: list[str], tmp_path: Path) -> str:
    """CALVIN's chains through lerobot-eval (one short chain), then CALVIN's table."""
    output = tmp_path / "eval"
    run(
        [
            str(BIN / "lerobot-eval"),
            f"--policy.path={checkpoint}",
            "--env.type=calvin",
            "--env.task=long_horizon",
            "--env.episode_length=20",
            *env_flags,
            f"--rename_map={json.dumps(rename_map)}",
            "--eval.n_episodes=1",
            "--eval.batch_size=1",
            f"--output_dir={output}",
        ],
        tmp_path,
    )
    table = run([sys.executable, "-m", "gym_calvin.protocol.results", str(output / "eval_info.json")], tmp_path)
    assert "| Chains | SR 1 |" in table and "Avg. Len." in table
    return table


TRAIN_FLAGS = ["--steps=2", "--batch_size=4", "--num_workers=0", "--save_freq=2", "--trackio.enable=false"]


@pytest.mark.slow
@pytest.mark.parametrize("layout", sorted(HUB_LAYOUTS))
def test_mdt_trains_on_each_layout_and_lerobot_eval_prints_calvins_table(converted, layout, tmp_path):
    train_flags, rename_map, env_flags = LAYOUT_RUNS[layout]
    output = tmp_path / "train"
    run(
        [
            sys.executable,
            "-m",
            "lerobot_mdt.train",
            *tiny_policy_args("cpu_image"),
            "--policy.goal_modalities=language_only",
            *train_flags,
            f"--dataset.repo_id=hub/{layout}",
            f"--dataset.root={converted[layout]}",
            *TRAIN_FLAGS,
            f"--output_dir={output}",
        ],
        tmp_path,
    )
    checkpoint = output / "checkpoints" / "last" / "pretrained_model"
    config = json.loads((checkpoint / "config.json").read_text())
    assert list(config["output_features"]) == ["action"]
    print(evaluate_and_print_table(checkpoint, rename_map, env_flags, tmp_path))


@pytest.mark.slow
def test_stock_act_trains_on_the_traly_layout_and_evaluates_with_absolute_actions(converted, tmp_path):
    output = tmp_path / "train"
    act = ["--policy.type=act", "--policy.device=cpu", "--policy.push_to_hub=false", "--policy.chunk_size=10"]
    act += ["--policy.n_action_steps=10", "--policy.dim_model=32", "--policy.dim_feedforward=64"]
    act += ["--policy.n_encoder_layers=1", "--policy.n_decoder_layers=1", "--policy.use_vae=false"]
    act += ["--policy.pretrained_backbone_weights=null"]
    run(
        [
            str(BIN / "lerobot-train"),
            *act,
            "--dataset.repo_id=hub/traly",
            f"--dataset.root={converted['traly']}",
            *TRAIN_FLAGS,
            f"--output_dir={output}",
        ],
        tmp_path,
    )
    checkpoint = output / "checkpoints" / "last" / "pretrained_model"
    _, rename_map, _ = LAYOUT_RUNS["traly"]
    print(evaluate_and_print_table(checkpoint, rename_map, ["--env.action_mode=absolute"], tmp_path))
    # Without the rename map LeRobot stops on the cameras' names and says how to map them.
    command = [str(BIN / "lerobot-eval"), f"--policy.path={checkpoint}", "--env.type=calvin", "--eval.n_episodes=1"]
    out = subprocess.run([*command, f"--output_dir={tmp_path / 'unmapped'}"], capture_output=True, text=True)
    assert out.returncode != 0 and "--rename_map" in out.stdout + out.stderr
