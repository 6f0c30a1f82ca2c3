"""Batches per second of a state-only play dataset: LeRobot's reader against the same dataset held
in memory (`lerobot_mdt.in_memory.InMemoryStateDataset`), in one process, as lerobot-train
loads them (shuffled batches, MDT's 10-action chunk, `--num_workers=0`).

    .venv/bin/python scripts/benchmark_loader.py outputs/main/play_D_150000_relative --batches 40
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import torch
from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata

from lerobot_mdt.in_memory import InMemoryStateDataset

CHUNK_SIZE = 10  # MDT's action chunk (docs/mdt.md)


def batches_per_second(dataset, batch_size: int, batches: int, seed: int = 0) -> float:
    loader = torch.utils.data.DataLoader(
        dataset, batch_size=batch_size, shuffle=True, num_workers=0, generator=torch.Generator().manual_seed(seed)
    )
    iterator = iter(loader)
    next(iterator)  # first batch: sampler and worker set-up
    start = time.perf_counter()
    for _ in range(batches):
        next(iterator)
    return batches / (time.perf_counter() - start)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("root", type=Path, help="a state-only LeRobotDataset (e.g. the main job's play data)")
    parser.add_argument("--batch-size", type=int, default=128)
    parser.add_argument("--batches", type=int, default=40)
    args = parser.parse_args(argv)
    repo_id = f"local/{args.root.name}"
    fps = LeRobotDatasetMetadata(repo_id, root=args.root).fps
    dataset = LeRobotDataset(repo_id, root=args.root, delta_timestamps={"action": [k / fps for k in range(CHUNK_SIZE)]})
    start = time.perf_counter()
    held = InMemoryStateDataset(dataset)
    load_s = time.perf_counter() - start
    reader = batches_per_second(dataset, args.batch_size, args.batches)
    memory = batches_per_second(held, args.batch_size, args.batches)
    print(f"{len(dataset):,} frames, batch {args.batch_size}, {args.batches} batches each, one process")
    print(f"LeRobot reader:  {reader:8.1f} batches/s ({reader * args.batch_size:,.0f} samples/s)")
    print(f"held in memory:  {memory:8.1f} batches/s ({memory * args.batch_size:,.0f} samples/s)")
    print(f"loading into memory: {load_s:.1f} s")
    print(f"ratio: {memory / reader:.1f}x")


if __name__ == "__main__":
    main()
