"""MDT as LeRobot's callers use it outside a batched rollout: acting on one dataset item, and loading a
config to act (lerobot-eval) without the notes that only training needs."""

from __future__ import annotations

import logging

import torch
from lerobot.configs import PreTrainedConfig
from lerobot.datasets import LeRobotDataset, LeRobotDatasetMetadata
from lerobot.datasets.factory import resolve_delta_timestamps
from policy_helpers import raw_batch, tiny_policy

from gym_calvin.data.synthetic import write_synthetic_play_dataset
from lerobot_mdt import make_mdt_pre_post_processors


def test_select_action_acts_on_one_dataset_item_that_carries_its_action_chunk(tmp_path):
    """LeRobot's preprocessor batches one item's observations but not its (chunk_size, 7) action."""
    root = write_synthetic_play_dataset(tmp_path / "play", num_episodes=1, frames_per_episode=20, cameras=False)
    policy, _, _ = tiny_policy("cpu")
    meta = LeRobotDatasetMetadata("local/synthetic_play", root=root)
    timestamps = resolve_delta_timestamps(policy.config, meta)
    item = LeRobotDataset("local/synthetic_play", root=root, delta_timestamps=timestamps)[15]
    assert item["action"].shape == (policy.config.chunk_size, 7) and item["task"]  # a labelled frame
    pre, post = make_mdt_pre_post_processors(policy.config, dataset_stats=meta.stats)
    policy.eval()
    action = post(policy.select_action(pre(item)))
    assert action.shape == (1, 7) and torch.isfinite(action).all()


def warnings(caplog) -> list[str]:
    return [record.getMessage() for record in caplog.records if record.levelno == logging.WARNING]


def test_one_kind_of_goal_is_noted_once_when_training_and_not_when_a_checkpoint_loads(tmp_path, caplog):
    policy, pre, _ = tiny_policy("cpu", goal_modalities="language_only", image_goal_fraction=0.5)
    policy.save_pretrained(tmp_path / "policy")
    with caplog.at_level(logging.WARNING):
        PreTrainedConfig.from_pretrained(tmp_path / "policy")  # as lerobot-eval reads --policy.path
    assert warnings(caplog) == []

    batch = pre(raw_batch(policy.config, tasks=["open the drawer"] * 4))
    policy.train()
    with caplog.at_level(logging.WARNING):
        for _ in range(2):
            policy.forward(batch)
    alignment, fraction = warnings(caplog)  # once each, at the first step
    assert "goal_modalities='language_only'" in alignment and "alignment loss" in alignment
    assert "use_goal_alignment" not in alignment  # a field the user did not set
    assert "image_goal_fraction=0.5 has no effect" in fraction
