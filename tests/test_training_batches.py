"""What `python -m lerobot_mdt.train` trains on, read through LeRobot's own DataLoader: every batch the
policy's forward receives holds MDT's language share, the samples' goal frames and the keys
`--policy.dataset_keys` renames, served from memory; a view that LeRobot's batched reads
(`__getitems__`) went round fails here. MDT's views forward metadata only, and refuse a stream."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from policy_helpers import tiny_policy_args
from torch.utils.data import IterableDataset

from lerobot_mdt.batch_inputs import GOAL_WINDOW_END
from lerobot_mdt.config_errors import ConfigError
from lerobot_mdt.dataset_keys import ReadKeysDataset, ReadPlan
from lerobot_mdt.labelled_share import LabelledShareDataset

EPISODES, FRAMES, LABELLED = 4, 10, 2  # the last 2 frames of each episode labelled: 20% of the frames
RECORDING_TRAIN = Path(__file__).with_name("recording_train.py")


def write_states_under_other_keys(root: Path) -> Path:
    """A camera-free play dataset whose robot state is stored as `state` (openpi's name)."""
    features = {
        "state": {"dtype": "float32", "shape": (15,), "names": None},
        "observation.environment_state": {"dtype": "float32", "shape": (24,), "names": None},
        "action": {"dtype": "float32", "shape": (7,), "names": None},
    }
    rng = np.random.default_rng(0)
    dataset = LeRobotDataset.create("local/states", fps=30, features=features, root=root)
    for episode in range(EPISODES):
        for frame in range(FRAMES):
            values = {key: rng.normal(size=f["shape"]).astype(np.float32) for key, f in features.items()}
            dataset.add_frame({**values, "task": f"push it {episode}" if frame >= FRAMES - LABELLED else ""})
        dataset.save_episode()
    dataset.finalize()
    return root


def train_args(root: Path, output_dir: Path, goal_modalities: str, steps: int, batch_size: int) -> list[str]:
    """`python -m lerobot_mdt.train` arguments for a tiny MDT on `write_states_under_other_keys`'s dataset."""
    return [
        *tiny_policy_args("cpu"),
        f"--policy.goal_modalities={goal_modalities}",
        '--policy.dataset_keys={"state": "observation.state"}',
        "--dataset.repo_id=local/states",
        f"--dataset.root={root}",
        f"--steps={steps}",
        f"--batch_size={batch_size}",
        "--num_workers=0",
        "--save_checkpoint=false",
        f"--output_dir={output_dir}",
        "--trackio.enable=false",
    ]


@pytest.mark.slow
def test_the_trainers_batches_are_mdts_language_samples_under_mdts_keys_from_memory(tmp_path):
    root = write_states_under_other_keys(tmp_path / "states")
    record = tmp_path / "record.json"
    steps, batch_size = 3, 8
    args = train_args(root, tmp_path / "train", "language_only", steps, batch_size)
    out = subprocess.run(
        [sys.executable, str(RECORDING_TRAIN), str(record), *args], capture_output=True, text=True, timeout=600
    )
    assert out.returncode == 0, out.stderr[-4000:]
    recorded = json.loads(record.read_text())
    assert len(recorded["batches"]) == steps
    for batch in recorded["batches"]:
        assert "observation.state" in batch["keys"] and "state" not in batch["keys"]
        # language_only: every sample a labelled one, with its window's last frame as its goal.
        assert len(batch["task"]) == batch_size and all(batch["task"]), batch["task"]
        assert batch["window_end"] is not None, f"no {GOAL_WINDOW_END} in {batch['keys']}"
        for index, end, task in zip(batch["index"], batch["window_end"], batch["task"], strict=True):
            episode = index // FRAMES
            assert index % FRAMES >= FRAMES - LABELLED and end == episode * FRAMES + FRAMES - 1
            assert task == f"push it {episode}"
    assert recorded["reader_frames"] == 0  # a camera-free dataset is served from memory, not by LeRobot's reader


@pytest.mark.slow
def test_the_held_out_loss_reads_the_split_under_mdts_keys_and_language_only_refuses_unlabelled_frames(tmp_path):
    root = write_states_under_other_keys(tmp_path / "states")
    held_out = ["--dataset.eval_split=0.25", "--eval_steps=2"]
    command = [sys.executable, "-m", "lerobot_mdt.train", *held_out]
    out = subprocess.run(
        [*command, *train_args(root, tmp_path / "both", "both", 2, 4)], capture_output=True, text=True, timeout=600
    )
    assert out.returncode == 0, out.stderr[-4000:]
    assert "step 2: eval_loss=" in out.stdout + out.stderr
    # 8 of the held-out episode's 10 frames are unlabelled: refused before training, not at step 2.
    out = subprocess.run(
        [*command, *train_args(root, tmp_path / "language", "language_only", 2, 4)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert out.returncode != 0 and "Creating policy" not in out.stdout + out.stderr
    refusal = "--eval_steps=2 scores the held-out episodes' own frames, and 8 of their 10"
    assert refusal in out.stderr, out.stderr[-2000:]


def test_a_view_forwards_metadata_but_no_way_of_reading_items_round_it(tmp_path):
    dataset = LeRobotDataset("local/states", root=write_states_under_other_keys(tmp_path / "states"))
    view = LabelledShareDataset(dataset, language_share=1.0)
    assert view.meta is dataset.meta and view.num_frames == dataset.num_frames == len(view)
    assert view.episodes is dataset.episodes and view.features == dataset.features
    for reads_items in ("get_raw_item", "select_columns", "reader", "_ensure_reader"):
        assert not hasattr(view, reads_items), reads_items


def test_a_streamed_dataset_is_refused_by_name():
    class Streamed(IterableDataset):
        def __iter__(self):
            return iter(())

    with pytest.raises(ConfigError, match=r"Streamed.*--dataset.streaming=false"):
        ReadKeysDataset(Streamed(), ReadPlan({}, frozenset()))
