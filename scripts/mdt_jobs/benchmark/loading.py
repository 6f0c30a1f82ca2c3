"""How fast MDT batches load from a play dataset through LeRobot's reader (the data section of
`scripts/benchmark.py`)."""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import torch
from lerobot.datasets import LeRobotDataset

from gym_calvin.data.dataset import FPS
from gym_calvin.data.synthetic import write_synthetic_play_dataset


def measure_data_loading(episodes: int, frames: int, batch_size: int, num_workers: int, n_batches: int) -> dict:
    """MDT batches (one frame of both cameras + state, 10-action chunks) from a synthetic play dataset
    of `episodes` x `frames` frames, through LeRobot's reader and a torch DataLoader."""
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "play"
        write_synthetic_play_dataset(root, num_episodes=episodes, frames_per_episode=frames, cameras=True)
        dataset = LeRobotDataset(
            "local/synthetic_play", root=root, delta_timestamps={"action": [i / FPS for i in range(10)]}
        )
        loader = torch.utils.data.DataLoader(
            dataset, batch_size=batch_size, shuffle=True, num_workers=num_workers, drop_last=True
        )
        iterator = iter(_cycle(loader))
        next(iterator)  # warm-up: workers start, decoders open
        start = time.perf_counter()
        for _ in range(n_batches):
            batch = next(iterator)
        seconds = time.perf_counter() - start
        shapes = {k: list(v.shape) for k, v in batch.items() if isinstance(v, torch.Tensor)}
    return {
        "batch_size": batch_size,
        "num_workers": num_workers,
        "batches": n_batches,
        "samples_per_s": n_batches * batch_size / seconds,
        "frames_in_dataset": episodes * frames,
        "shapes": shapes,
    }


def _cycle(loader):
    while True:
        yield from loader
