"""The frozen goal tower's per-frame embedding cache: its size, its contents, its keys, one build
shared by concurrent processes, and the policy's use of it in training."""

from __future__ import annotations

import os

import pytest
import torch
import torch.multiprocessing as mp
from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata
from policy_helpers import STATIC, tiny_config

from gym_calvin.data.synthetic import write_synthetic_play_dataset
from lerobot_mdt.batch_inputs import GOAL_IMAGE_EMBEDDING
from lerobot_mdt.encoders import ClipImageTower
from lerobot_mdt.goal_cache import CACHE_DIR, GoalEmbeddingCache
from lerobot_mdt.goal_conditioning import GoalConditioning

TOWER = "MDT-Tiny-CLIP"
REPO_ID = "local/synthetic_play"
FRAMES_PER_EPISODE = 12


def random_tower(seed: int) -> ClipImageTower:
    """A tiny CLIP image tower with random weights drawn from `seed` (no download)."""
    torch.manual_seed(seed)
    return ClipImageTower(TOWER, None)


def count_calls(module: torch.nn.Module) -> list:
    """A list that grows by one at each forward of module."""
    calls = []
    module.register_forward_hook(lambda *_: calls.append(1))
    return calls


@pytest.fixture(scope="module")
def dataset_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("cache") / "play"
    return write_synthetic_play_dataset(root, num_episodes=3, frames_per_episode=FRAMES_PER_EPISODE, labelled_window=6)


def fresh_copy(root, tmp_path):
    """A copy of the dataset without its cache (tests that rebuild must not share one)."""
    import shutil

    copy = tmp_path / "play"
    shutil.copytree(root, copy, ignore=shutil.ignore_patterns(CACHE_DIR))
    return copy


def test_the_cache_holds_the_towers_embeddings_in_two_bytes_a_value(dataset_root, tmp_path):
    root = fresh_copy(dataset_root, tmp_path)
    meta = LeRobotDatasetMetadata(REPO_ID, root=root)
    tower = random_tower(0)
    cache = GoalEmbeddingCache(meta, STATIC, tower, TOWER, batch_size=5)
    n = meta.total_frames
    assert cache.embeddings.shape == (n, tower.embed_dim)
    folder_bytes = sum(p.stat().st_size for p in (root / CACHE_DIR).iterdir())
    # Embeddings, not frames (a 200x200 frame is 120 kB): 2 bytes a value, plus the npy header and the manifest.
    assert folder_bytes <= n * 2 * tower.embed_dim + 1024
    assert not list((root / CACHE_DIR).glob("*partial*"))
    dataset = LeRobotDataset(REPO_ID, root=root)
    index = torch.tensor([0, 7, FRAMES_PER_EPISODE + 3, n - 1])
    frames = torch.stack([dataset[int(i)][STATIC] for i in index])
    with torch.no_grad():
        expected = tower(frames)
    torch.testing.assert_close(cache[index].float(), expected, atol=2e-3, rtol=2e-3)


def test_another_tower_builds_its_own_cache_and_the_same_one_reuses_it(dataset_root, tmp_path):
    root = fresh_copy(dataset_root, tmp_path)
    meta = LeRobotDatasetMetadata(REPO_ID, root=root)
    first = GoalEmbeddingCache(meta, STATIC, random_tower(0), TOWER)
    other_tower = random_tower(1)
    other_calls = count_calls(other_tower)
    other = GoalEmbeddingCache(meta, STATIC, other_tower, TOWER)
    assert other_calls and other.path != first.path
    assert not torch.allclose(first[torch.arange(4)].float(), other[torch.arange(4)].float())
    same_tower = random_tower(0)
    same_calls = count_calls(same_tower)
    again = GoalEmbeddingCache(meta, STATIC, same_tower, TOWER)
    assert not same_calls and again.path == first.path
    assert len(list((root / CACHE_DIR).glob("*.npy"))) == 2


def test_a_changed_dataset_rebuilds_the_cache(dataset_root, tmp_path):
    root = fresh_copy(dataset_root, tmp_path)
    meta = LeRobotDatasetMetadata(REPO_ID, root=root)
    before = GoalEmbeddingCache(meta, STATIC, random_tower(0), TOWER).manifest["fingerprint"]
    data_file = next(root.glob("data/**/*.parquet"))
    stat = data_file.stat()
    os.utime(data_file, ns=(stat.st_atime_ns, stat.st_mtime_ns + 10**9))
    tower = random_tower(0)
    calls = count_calls(tower)
    rebuilt = GoalEmbeddingCache(meta, STATIC, tower, TOWER)
    assert calls and rebuilt.manifest["fingerprint"] != before


def _build_in_process(rank: int, root: str, barrier, results) -> None:
    meta = LeRobotDatasetMetadata(REPO_ID, root=root)
    tower = random_tower(0)
    calls = count_calls(tower)
    barrier.wait()  # both construct the cache at the same moment
    cache = GoalEmbeddingCache(meta, STATIC, tower, TOWER, batch_size=2)
    results[rank] = (len(calls), torch.from_numpy(cache.embeddings[:].copy()))


def test_two_processes_build_the_cache_once_and_read_the_same_embeddings(dataset_root, tmp_path):
    root = fresh_copy(dataset_root, tmp_path)
    manager = mp.Manager()
    results = manager.dict()
    mp.spawn(_build_in_process, args=(str(root), manager.Barrier(2), results), nprocs=2, join=True)
    calls = sorted(results[rank][0] for rank in (0, 1))
    batches = 3 * -(-FRAMES_PER_EPISODE // 2)  # one tower call per 2 frames of each episode
    assert calls == [0, batches]  # one process built, the other waited and loaded
    assert torch.equal(results[0][1], results[1][1])


def test_training_reads_goal_embeddings_from_the_cache_without_the_tower(dataset_root, tmp_path):
    root = fresh_copy(dataset_root, tmp_path)
    meta = LeRobotDatasetMetadata(REPO_ID, root=root)
    config = tiny_config("code_mdt")
    goals = GoalConditioning(config, None, meta.stats, meta)  # None: random towers
    assert not (root / CACHE_DIR).exists()  # built on first use, on the tower's device by then
    index = torch.tensor([0, 5, 20, 30])
    batch = goals.add_play_goals({"index": index}, torch.zeros(4, dtype=torch.bool))
    assert GOAL_IMAGE_EMBEDDING in batch and "observation.images.goal" not in batch
    calls = count_calls(goals.goal_image_tower)
    embedding = goals.goal_frame_input(batch, augment=True)
    assert not calls and embedding.dtype == torch.float32
    torch.testing.assert_close(embedding, batch[GOAL_IMAGE_EMBEDDING])
    index = torch.tensor([6, 11, 18, 30])  # labelled frames: their goals are their windows' ends
    goal_index = goals.play_goals.goal_index(index, torch.ones(4, dtype=torch.bool))
    labelled = goals.add_play_goals({"index": index}, torch.ones(4, dtype=torch.bool))
    dataset = LeRobotDataset(REPO_ID, root=root)
    with torch.no_grad():
        expected = goals.goal_image_tower(torch.stack([dataset[int(i)][STATIC] for i in goal_index]))
    torch.testing.assert_close(labelled[GOAL_IMAGE_EMBEDDING], expected, atol=2e-3, rtol=2e-3)
