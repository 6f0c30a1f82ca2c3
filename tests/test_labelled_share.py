"""MDT's training batches from sparse labels (`LabelledShareDataset`, `python -m lerobot_mdt.train`):
full batches of labelled samples with language goals only, MDT's language share with both goal passes,
whatever the dataset's label density, through LeRobot's own sampler; no zero-loss or shrinking batch."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
import torch
from lerobot.datasets import EpisodeAwareSampler
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from policy_helpers import tiny_policy, tiny_policy_args

from gym_calvin.data.dataset import LanguageWindow, PlayDatasetWriter, read_language_annotations
from gym_calvin.data.synthetic import write_synthetic_play_dataset
from lerobot_mdt import MDTPolicy
from lerobot_mdt.batch_inputs import GOAL_WINDOW_END
from lerobot_mdt.in_memory import InMemoryStateDataset
from lerobot_mdt.labelled_share import LabelledShareDataset
from lerobot_mdt.train import mdt_training_dataset

CHUNK = [k / 30 for k in range(10)]  # the action chunk's delta timestamps at 30 fps


@pytest.fixture(scope="module")
def sparse_root(tmp_path_factory):
    """4 episodes of 100 frames, the last frame of each labelled: 1% of the frames."""
    root = tmp_path_factory.mktemp("sparse") / "play"
    return write_synthetic_play_dataset(root, num_episodes=4, frames_per_episode=100, labelled_window=1, cameras=False)


def lerobot_batches(dataset, batch_size: int, n: int, seed: int = 0) -> list[dict]:
    """Batches drawn as lerobot-train draws them: its EpisodeAwareSampler over the dataset's episodes."""
    sampler = EpisodeAwareSampler(
        dataset.meta.episodes["dataset_from_index"],
        dataset.meta.episodes["dataset_to_index"],
        episode_indices_to_use=dataset.episodes,
        shuffle=True,
        seed=seed,
        absolute_to_relative_idx=dataset.absolute_to_relative_idx,
    )
    loader = torch.utils.data.DataLoader(dataset, batch_size=batch_size, sampler=sampler, drop_last=False)
    batches = []
    while len(batches) < n:
        batches.extend(loader)
    return batches[:n]


def test_language_only_batches_are_full_batches_of_labelled_samples_at_one_percent_labels(sparse_root):
    plain = LeRobotDataset("local/synthetic_play", root=sparse_root, delta_timestamps={"action": CHUNK})
    assert sum(1 for t in plain.hf_dataset["task_index"] if plain.meta.tasks.index[int(t)]) == 4  # 1% labelled
    dataset = InMemoryStateDataset(plain)
    # LeRobot's own batches: mostly without a single labelled frame.
    own = lerobot_batches(dataset, 32, 6)
    assert sum(sum(bool(t) for t in b["task"]) for b in own) < 12
    share = LabelledShareDataset(dataset, language_share=1.0)
    assert share.num_samples == 4 and len(share) == len(plain)
    policy, pre, _ = tiny_policy("cpu", goal_modalities="language_only")
    policy = MDTPolicy(policy.config, dataset_meta=plain.meta)
    last_frames = {int(e) - 1 for e in plain.meta.episodes["dataset_to_index"]}
    for batch in lerobot_batches(share, 32, 6):
        assert len(batch["task"]) == 32 and all(batch["task"])
        assert set(batch["index"].tolist()) <= last_frames
        assert torch.equal(batch[GOAL_WINDOW_END], batch["index"])  # one-frame windows: the goal is the frame
        loss, info = policy.forward(pre(batch))
        assert torch.isfinite(loss) and loss.item() > 0 and info["language_fraction"] == 1.0


def test_both_goal_passes_draw_the_configured_language_share_of_every_batch(sparse_root):
    dataset = InMemoryStateDataset(
        LeRobotDataset("local/synthetic_play", root=sparse_root, delta_timestamps={"action": CHUNK})
    )
    share = LabelledShareDataset(dataset, language_share=0.5)
    shares = []
    for batch in lerobot_batches(share, 64, 12):
        labelled = torch.tensor([bool(t) for t in batch["task"]])
        shares.append(labelled.float().mean().item())
        assert (batch[GOAL_WINDOW_END][~labelled] == -1).all() and (batch[GOAL_WINDOW_END][labelled] >= 0).all()
        assert 0.3 <= shares[-1] <= 0.7
    assert abs(np.mean(shares) - 0.5) < 0.05


def test_a_batch_holds_the_samples_its_positions_serve_one_by_one(sparse_root):
    """torch's DataLoader reads a batch through __getitems__ and one item (batch_size=None) through
    __getitem__: the same samples from the same random draws."""
    dataset = LeRobotDataset("local/synthetic_play", root=sparse_root, delta_timestamps={"action": CHUNK})
    share = LabelledShareDataset(dataset, language_share=0.5)
    positions = [3, 250, 3, 399, 0, 117, 42, 301]
    torch.manual_seed(1)
    batch = next(iter(torch.utils.data.DataLoader(share, batch_size=len(positions), sampler=positions)))
    torch.manual_seed(1)
    items = list(torch.utils.data.DataLoader(share, batch_size=None, sampler=positions))
    assert batch["task"] == [item["task"] for item in items] and any(batch["task"]) and not all(batch["task"])
    for key in ("index", "action", GOAL_WINDOW_END):
        assert torch.equal(batch[key], torch.stack([item[key] for item in items])), key


def write_still_episode(root, windows: list[LanguageWindow], frames: int = 30):
    with PlayDatasetWriter(root, "local/still", cameras=False) as writer:
        for _ in range(frames):
            writer.add_frame(
                {
                    "observation.state": np.zeros(15, np.float32),
                    "observation.environment_state": np.zeros(24, np.float32),
                    "action": np.zeros(7, np.float32),
                    "absolute_action": np.zeros(7, np.float32),
                }
            )
        writer.save_episode(windows=windows)
    return LeRobotDataset("local/still", root=root)


def test_overlapping_windows_are_two_samples_with_their_own_sentences_and_goals(tmp_path):
    windows = [LanguageWindow(0, 19, "open_drawer", "open the drawer"), LanguageWindow(10, 29, "push", "push it")]
    dataset = write_still_episode(tmp_path / "overlap", windows)
    assert len(read_language_annotations(dataset.root)) == 2
    share = LabelledShareDataset(dataset, language_share=1.0)
    assert share.num_samples == 40  # frames 10-19 twice, once per window
    torch.manual_seed(0)
    seen = {}
    for position in range(400):
        item = share[position % len(share)]
        seen.setdefault(int(item["index"]), set()).add((item["task"], int(item[GOAL_WINDOW_END])))
    assert seen[15] == {("open the drawer", 19), ("push it", 29)}
    assert seen[5] == {("open the drawer", 19)} and seen[25] == {("push it", 29)}


def test_a_dataset_without_labels_is_refused_for_language_goals(tmp_path):
    with pytest.raises(ValueError, match="no labelled frames"):
        LabelledShareDataset(write_still_episode(tmp_path / "unlabelled", []), language_share=1.0)


def test_unlabelled_rows_with_language_goals_only_and_a_batch_without_goals_are_errors():
    """No silent dropping (a shrinking batch) and no constant zero loss."""
    from policy_helpers import raw_batch

    policy, pre, _ = tiny_policy("cpu", goal_modalities="language_only")
    with pytest.raises(ValueError, match=r"2 of the batch's 4 samples have an empty 'task'.*lerobot_mdt.train"):
        policy.forward(pre(raw_batch(policy.config, tasks=["open the drawer", "", "press the button", ""])))
    with pytest.raises(ValueError, match=r"4 of the batch's 4"):
        policy.forward(pre(raw_batch(policy.config, tasks=[""] * 4)))
    policy, pre, _ = tiny_policy("cpu", goal_modalities="vision_only")
    batch = {k: v for k, v in pre(raw_batch(policy.config)).items() if not k.startswith("observation.goal.")}
    with pytest.raises(ValueError, match="needs a goal"):
        policy.forward(batch)


def test_mdt_training_dataset_follows_the_policy_config(sparse_root):
    plain = LeRobotDataset("local/synthetic_play", root=sparse_root)
    for modalities, share in (("language_only", 1.0), ("both", 0.25)):
        config = tiny_policy("cpu", goal_modalities=modalities, language_batch_fraction=0.25)[0].config
        wrapped = mdt_training_dataset(plain, config)
        assert isinstance(wrapped, LabelledShareDataset) and wrapped.language_share == share
        assert isinstance(wrapped.dataset, InMemoryStateDataset)
    config = tiny_policy("cpu", goal_modalities="vision_only")[0].config
    assert isinstance(mdt_training_dataset(plain, config), InMemoryStateDataset)


@pytest.mark.slow
def test_mdt_train_trains_language_goals_only_on_one_percent_labels(sparse_root, tmp_path):
    args = [
        *tiny_policy_args("cpu"),
        "--policy.goal_modalities=language_only",
        "--dataset.repo_id=local/synthetic_play",
        f"--dataset.root={sparse_root}",
        "--steps=3",
        "--batch_size=16",
        "--save_freq=3",
        "--log_freq=1",
        "--num_workers=0",
        "--trackio.enable=false",
    ]
    out = subprocess.run(
        [sys.executable, "-m", "lerobot_mdt.train", *args, f"--output_dir={tmp_path / 'train'}"],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert out.returncode == 0, out.stderr[-4000:]
    assert (tmp_path / "train" / "checkpoints" / "000003" / "pretrained_model" / "model.safetensors").exists()
    # The plain trainer draws LeRobot's own batches, which have unlabelled frames: refused by name.
    plain = subprocess.run(
        [str(sys.executable).replace("python", "lerobot-train"), *args, f"--output_dir={tmp_path / 'plain'}"],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert plain.returncode != 0 and "lerobot_mdt.train" in plain.stdout + plain.stderr
