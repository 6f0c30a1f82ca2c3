"""MDT trained through the unchanged lerobot-train follows goal states and language goals.

The synthetic play data (gym_calvin.data.synthetic) pushes a point in one of four directions per
episode; only the goal says which. A policy that ignores its goal is right 25% of the time.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
import torch
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from lerobot.processor import PolicyProcessorPipeline
from lerobot.processor.converters import policy_action_to_transition, transition_to_policy_action

from gym_calvin.data.synthetic import DIRECTIONS, write_synthetic_play_dataset
from lerobot_mdt import MDTPolicy

CHANCE = 1 / len(DIRECTIONS)


def direction_index(xy: torch.Tensor) -> torch.Tensor:
    """Which of DIRECTIONS (right, left, forward, back) a mean action points to."""
    targets = torch.tensor([d for d, _ in DIRECTIONS.values()])
    return (xy @ targets.t()).argmax(-1)


@pytest.mark.slow
def test_policy_trained_with_lerobot_train_follows_state_and_language_goals(tmp_path):
    root = write_synthetic_play_dataset(
        tmp_path / "play", num_episodes=16, frames_per_episode=60, cameras=False, labelled_window=20, seed=0
    )
    out = tmp_path / "train"
    command = [
        str(Path(sys.executable).with_name("lerobot-train")),
        "--policy.type=mdt",
        "--policy.preset=cpu",
        "--policy.hidden_dim=64",
        "--policy.n_encoder_layers=1",
        "--policy.n_decoder_layers=2",
        "--policy.device=cpu",
        "--policy.scheduler_warmup_steps=20",
        "--policy.goal_min_window=5",
        "--policy.goal_max_window=20",
        "--policy.goal_action_offset=5",
        "--dataset.repo_id=local/synthetic_play",
        f"--dataset.root={root}",
        "--steps=300",
        "--batch_size=32",
        "--save_freq=300",
        "--log_freq=100",
        "--num_workers=0",
        f"--output_dir={out}",
        "--trackio.enable=false",
        "--seed=0",
    ]
    result = subprocess.run(command, capture_output=True, text=True, timeout=900)
    assert result.returncode == 0, result.stderr[-4000:]

    checkpoint = out / "checkpoints" / "last" / "pretrained_model"
    policy = MDTPolicy.from_pretrained(checkpoint)
    policy.eval()
    pre = PolicyProcessorPipeline.from_pretrained(checkpoint, config_filename="policy_preprocessor.json")
    post = PolicyProcessorPipeline.from_pretrained(
        checkpoint,
        config_filename="policy_postprocessor.json",
        to_transition=policy_action_to_transition,
        to_output=transition_to_policy_action,
    )
    dataset = LeRobotDataset("local/synthetic_play", root=root)
    episodes = range(16)
    frames = [dataset[e * 60 + 5] for e in episodes]  # early, unlabelled frames
    goals = [dataset[e * 60 + 30] for e in episodes]
    truth = torch.tensor([e % len(DIRECTIONS) for e in episodes])
    sentences = [s for _, s in DIRECTIONS.values()]
    batch = {
        "observation.state": torch.stack([f["observation.state"] for f in frames]),
        "observation.environment_state": torch.stack([f["observation.environment_state"] for f in frames]),
    }
    torch.manual_seed(0)
    by_state = policy.predict_action_chunk(
        pre(
            {
                **batch,
                "task": [""] * len(frames),
                "observation.goal.state": torch.stack([g["observation.state"] for g in goals]),
                "observation.goal.environment_state": torch.stack([g["observation.environment_state"] for g in goals]),
            }
        )
    )
    by_language = policy.predict_action_chunk(pre({**batch, "task": [sentences[int(t)] for t in truth]}))
    # The chunks are normalised actions: back to the dataset's units before reading their direction.
    by_state, by_language = (post(chunk.flatten(0, 1)).view_as(chunk) for chunk in (by_state, by_language))
    state_accuracy = (direction_index(by_state[..., :2].mean(1)) == truth).float().mean().item()
    language_accuracy = (direction_index(by_language[..., :2].mean(1)) == truth).float().mean().item()
    print(
        f"goal-following accuracy (chance {CHANCE:.0%}): "
        f"goal state {state_accuracy:.0%}, language {language_accuracy:.0%}"
    )
    assert state_accuracy > 2 * CHANCE
    assert language_accuracy > 2 * CHANCE
