"""Goal sampling from play data and the latent goal alignment loss."""

from __future__ import annotations

import math
import os

import numpy as np
import pytest
import torch
import torch.distributed as dist
import torch.multiprocessing as mp
import torch.nn.functional as F
from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata
from policy_helpers import tiny_config

from gym_calvin.data.synthetic import write_synthetic_play_dataset
from lerobot_mdt.batch_inputs import GOAL_WINDOW_END
from lerobot_mdt.contrastive import symmetric_info_nce
from lerobot_mdt.goal_conditioning import GoalConditioning
from lerobot_mdt.goals import PlayGoals, goal_offsets


def test_geometric_goal_offsets_follow_the_truncated_law():
    n, p = 200_000, 0.1
    offsets = goal_offsets(n, "geometric", p=p, generator=torch.Generator().manual_seed(0)).numpy()
    w = offsets - 10
    assert w.min() >= 21 and w.max() <= 50
    ks = np.arange(21, 51)
    pmf = (1 - p) ** (ks - 2)
    pmf /= pmf.sum()
    empirical = np.bincount(w, minlength=51)[21:51] / n
    # Each bin within 4 standard errors of the exact probability.
    assert np.all(np.abs(empirical - pmf) < 4 * np.sqrt(pmf * (1 - pmf) / n))


def test_rejection_sampling_of_the_rule_has_the_same_law():
    rng = np.random.default_rng(0)
    draws = 1 + rng.geometric(0.1, size=2_000_000)
    kept = draws[(draws >= 21) & (draws <= 50)]
    ours = goal_offsets(len(kept), "geometric", generator=torch.Generator().manual_seed(1)).numpy() - 10
    assert abs(kept.mean() - ours.mean()) < 0.05
    assert abs(np.median(kept) - np.median(ours)) <= 1


def test_uniform_goal_offsets_cover_the_window():
    w = goal_offsets(30_000, "uniform", generator=torch.Generator().manual_seed(0)).numpy() - 10
    counts = np.bincount(w, minlength=51)[21:51]
    assert w.min() == 21 and w.max() == 50
    assert counts.min() > 0.8 * counts.mean()


def test_goals_stay_in_their_episode_and_labelled_frames_take_their_window_end(tmp_path):
    root = write_synthetic_play_dataset(tmp_path / "play", num_episodes=4, frames_per_episode=30, labelled_window=12)
    meta = LeRobotDatasetMetadata("local/synthetic_play", root=root)
    goals = PlayGoals(meta, state_keys=["observation.environment_state"], image_key="observation.images.static")
    index = torch.arange(goals.num_frames).repeat(20)
    episode_of = index // 30
    unlabelled = goals.goal_index(index, torch.zeros_like(index, dtype=torch.bool))
    assert torch.all(unlabelled >= index)
    assert torch.all(unlabelled // 30 == episode_of)  # never crosses an episode boundary
    assert torch.all((unlabelled == episode_of * 30 + 29) | (unlabelled - index >= 31))
    labelled = goals.goal_index(index, torch.ones_like(index, dtype=torch.bool))
    in_window = (index % 30) >= 18
    assert torch.all(labelled[in_window] == episode_of[in_window] * 30 + 29)
    # The goal inputs are the dataset's own frames, decoded on demand from its videos (no copy).
    dataset = LeRobotDataset("local/synthetic_play", root=root)
    frames = (5, 47, 5, 119, 31)
    batch = goals.goals(torch.tensor(frames), torch.device("cpu"))
    for row, frame in enumerate(frames):
        item = dataset[frame]
        assert torch.equal(batch["observation.environment_state"][row], item["observation.environment_state"])
        assert torch.equal(batch["observation.images.static"][row], item["observation.images.static"])
    assert not (root / ".mdt_goal_cache").exists()


def test_a_labelled_sample_takes_the_window_end_the_batch_gives(tmp_path):
    root = write_synthetic_play_dataset(tmp_path / "play", num_episodes=2, frames_per_episode=30, labelled_window=12)
    meta = LeRobotDatasetMetadata("local/synthetic_play", root=root)
    goals = PlayGoals(meta, state_keys=["observation.environment_state"], image_key=None)
    index = torch.tensor([20, 21, 50, 3])
    has_language = torch.tensor([True, True, True, False])
    window_end = torch.tensor([24, -1, 55, 10])  # -1: no window of its own, the run of its task then
    goal = goals.goal_index(index, has_language, window_end=window_end)
    assert goal[:3].tolist() == [24, 29, 55]
    assert 3 < goal[3] <= 29 and goal[3] != 10  # unlabelled: a sampled future frame, whatever is given
    # The policy's goal conditioning passes on the window end that the labelled-frame sampler puts in the batch.
    config = tiny_config("cpu", language_encoder="clip")
    conditioning = GoalConditioning(config, None, meta.stats, meta)  # None: random towers
    batch = {"index": index[:3], GOAL_WINDOW_END: window_end[:3]}
    batch = conditioning.add_play_goals(batch, has_language[:3])
    assert torch.equal(
        batch["observation.goal.environment_state"], goals.states["observation.environment_state"][[24, 29, 55]]
    )


def test_symmetric_info_nce_equals_its_closed_form():
    g = torch.Generator().manual_seed(0)
    a, b = torch.randn(5, 8, generator=g), torch.randn(5, 8, generator=g)
    logit_scale = torch.tensor(math.log(1 / 0.07))
    an, bn = F.normalize(a, dim=-1).numpy(), F.normalize(b, dim=-1).numpy()
    logits = (1 / 0.07) * an @ bn.T

    def cross_entropy(m: np.ndarray) -> float:
        return float(np.mean([-m[i, i] + np.log(np.exp(m[i]).sum()) for i in range(len(m))]))

    expected = (cross_entropy(logits) + cross_entropy(logits.T)) / 2
    assert abs(symmetric_info_nce(a, b, logit_scale).item() - expected) < 1e-5


LOGIT_SCALE = math.log(1 / 0.07)


def _info_nce_rank(rank: int, a: torch.Tensor, b: torch.Tensor, rows: list[slice], port: int, results) -> None:
    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port))
    dist.init_process_group("gloo", rank=rank, world_size=2)
    local_a = a[rows[rank]].clone().requires_grad_(True)
    loss = symmetric_info_nce(local_a, b[rows[rank]], torch.tensor(LOGIT_SCALE))
    loss.backward()
    results[rank] = (loss.item(), local_a.grad.abs().sum().item())
    dist.destroy_process_group()


def info_nce_on_two_ranks(a: torch.Tensor, b: torch.Tensor, rows: list[slice], port_offset: int) -> dict:
    """(loss, summed |grad|) of each of two gloo processes that hold rows[rank] of the pairs."""
    results = mp.Manager().dict()
    port = 29_000 + (os.getpid() + port_offset) % 1000
    mp.spawn(_info_nce_rank, args=(a, b, rows, port, results), nprocs=2, join=True)
    return dict(results)


def test_alignment_uses_the_negatives_of_both_ranks():
    g = torch.Generator().manual_seed(0)
    a, b = torch.randn(6, 8, generator=g), torch.randn(6, 8, generator=g)
    results = info_nce_on_two_ranks(a, b, [slice(0, 3), slice(3, 6)], port_offset=0)
    full_batch = symmetric_info_nce(a, b, torch.tensor(LOGIT_SCALE)).item()
    local_only = symmetric_info_nce(a[:3], b[:3], torch.tensor(LOGIT_SCALE)).item()
    assert abs(results[0][0] - full_batch) < 1e-5 and abs(results[1][0] - full_batch) < 1e-5
    assert abs(results[0][0] - local_only) > 1e-3
    assert results[0][1] > 0 and results[1][1] > 0


def test_ranks_with_different_numbers_of_labelled_samples_align_over_all_of_them():
    g = torch.Generator().manual_seed(1)
    a, b = torch.randn(3, 8, generator=g), torch.randn(3, 8, generator=g)
    # Rank 1 has no labelled sample this step.
    results = info_nce_on_two_ranks(a, b, [slice(0, 3), slice(3, 3)], port_offset=500)
    expected = symmetric_info_nce(a, b, torch.tensor(LOGIT_SCALE)).item()
    assert results[0][0] == pytest.approx(expected, abs=1e-5) and results[1][0] == pytest.approx(expected, abs=1e-5)
    single = a[:1].clone().requires_grad_(True)
    one_pair = symmetric_info_nce(single, b[:1], torch.tensor(0.0))
    one_pair.backward()  # nothing to contrast: 0, and a backward like any other step's
    assert one_pair.item() == 0.0 and torch.all(single.grad == 0)


def test_key_state_goals_are_the_next_gripper_change_or_stop():
    from lerobot_mdt.goals import next_key_states

    n = 60
    robot_obs = np.zeros((n, 15), dtype=np.float32)
    robot_obs[:, 14] = 1.0
    robot_obs[25:, 14] = -1.0  # the gripper closes at frame 25
    robot_obs[:40, 0] = np.arange(40) * 0.01  # moving until frame 39, stopped from frame 40
    robot_obs[40:, 0] = 0.39
    episode_last = np.full(n, n - 1)
    goals = next_key_states(robot_obs, episode_last, min_offset=10)
    assert goals[0] == 25 and goals[15] == 25  # first key frame at least 10 ahead
    assert goals[16] == 40 and goals[30] == 40  # the stop
    assert goals[31] == n - 1  # nothing but the episode end after that
    assert np.all(goals >= np.minimum(np.arange(n) + 10, n - 1))
