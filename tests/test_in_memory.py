"""`lerobot_mdt.in_memory`: a camera-free dataset held in memory serves exactly LeRobot's items, and
`python -m lerobot_mdt.train` on it (at the dataset's own language share) is `lerobot-train` with the
same results."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from policy_helpers import tiny_policy_args
from torch.utils.data import DataLoader

from gym_calvin.data.synthetic import write_synthetic_play_dataset
from lerobot_mdt.in_memory import InMemoryStateDataset

CHUNK = [k / 30 for k in range(10)]  # the action chunk's delta timestamps at 30 fps


def assert_same_items(dataset, held, rows) -> None:
    for row in rows:
        expected, got = dataset[row], held[row]
        assert expected.keys() == got.keys()
        for key, value in expected.items():
            if isinstance(value, str):
                assert got[key] == value, (row, key)
            else:
                assert got[key].dtype == value.dtype and torch.equal(got[key], value), (row, key)


def test_items_match_lerobot_dataset_with_padding_at_episode_ends(tmp_path):
    root = write_synthetic_play_dataset(
        tmp_path / "play", num_episodes=3, frames_per_episode=14, labelled_window=6, cameras=False
    )
    dataset = LeRobotDataset("local/synthetic_play", root=root, delta_timestamps={"action": CHUNK})
    held = InMemoryStateDataset(dataset)
    assert len(held) == len(dataset) == 42 and held.num_episodes == 3 and held.meta is dataset.meta
    assert_same_items(dataset, held, range(len(dataset)))
    assert held[13]["action_is_pad"].tolist() == [False] + [True] * 9  # the episode's last frame
    # torch's DataLoader reads a batch through __getitems__, where the view gathers whole columns.
    order = [13, 0, 41, 13, 27, 14, 28, 5]
    for expected, got in zip(*(DataLoader(d, batch_size=4, sampler=order) for d in (dataset, held)), strict=True):
        assert expected.keys() == got.keys() and expected["task"] == got["task"]
        for key in expected.keys() - {"task"}:
            assert got[key].dtype == expected[key].dtype and torch.equal(got[key], expected[key]), key
    assert held[0]["task"] == "" and held[13]["task"] == "push the point to the right"


def test_items_match_for_a_dataset_restricted_to_some_episodes(tmp_path):
    root = write_synthetic_play_dataset(
        tmp_path / "play", num_episodes=4, frames_per_episode=12, labelled_window=6, cameras=False
    )
    dataset = LeRobotDataset("local/synthetic_play", root=root, episodes=[1, 3], delta_timestamps={"action": CHUNK})
    held = InMemoryStateDataset(dataset)
    assert len(held) == 24
    assert_same_items(dataset, held, range(len(dataset)))


def test_a_dataset_with_cameras_is_refused_by_name(tmp_path):
    root = write_synthetic_play_dataset(
        tmp_path / "play", num_episodes=1, frames_per_episode=6, labelled_window=3, cameras=True
    )
    with pytest.raises(ValueError, match="camera-free datasets only.*observation.images"):
        InMemoryStateDataset(LeRobotDataset("local/synthetic_play", root=root))


def logged_losses(log: str) -> list[str]:
    return re.findall(r"step:\d+ .*? loss:([0-9.]+)", log)


@pytest.mark.slow
def test_mdt_train_in_memory_logs_the_same_losses_as_lerobot_train(tmp_path):
    root = write_synthetic_play_dataset(tmp_path / "play", num_episodes=4, frames_per_episode=30, cameras=False)
    args = [
        *tiny_policy_args("cpu"),
        "--policy.goal_modalities=vision_only",  # the dataset's own frames: no language share to draw
        "--dataset.repo_id=local/synthetic_play",
        f"--dataset.root={root}",
        "--steps=4",
        "--batch_size=8",
        "--save_freq=4",
        "--log_freq=1",
        "--num_workers=0",
        "--seed=3",
        "--trackio.enable=false",
    ]
    logs = {}
    for name, entry in (
        ("lerobot", [str(Path(sys.executable).with_name("lerobot-train"))]),
        ("in_memory", [sys.executable, "-m", "lerobot_mdt.train"]),
    ):
        out = subprocess.run(
            [*entry, *args, f"--output_dir={tmp_path / name}"], capture_output=True, text=True, timeout=600
        )
        assert out.returncode == 0, out.stderr[-4000:]
        logs[name] = out.stdout + out.stderr
        assert (tmp_path / name / "checkpoints" / "000004" / "pretrained_model" / "model.safetensors").exists()
    assert len(logged_losses(logs["lerobot"])) == 4
    assert logged_losses(logs["in_memory"]) == logged_losses(logs["lerobot"])


def test_a_dataset_with_text_columns_is_refused_by_name():
    from types import SimpleNamespace

    from datasets import Dataset as ArrowDataset

    frames = ArrowDataset.from_dict({"index": [0, 1], "episode_index": [0, 0], "instruction": ["open", "close"]})
    dataset = SimpleNamespace(repo_id="local/text", meta=SimpleNamespace(camera_keys=[]), hf_dataset=frames)
    with pytest.raises(ValueError, match=r"numeric frame columns only.*\['instruction'\]"):
        InMemoryStateDataset(dataset)
