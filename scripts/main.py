"""The main job on an embedded default: make a play dataset, then train MDT on it with `lerobot-train`.

    .venv/bin/python scripts/main.py [--output-dir outputs/main] [--steps 200]

The dataset is the synthetic goal-reaching play data of `gym_calvin.synthetic` (both cameras,
sparse language); the policy is the `cpu_image` preset. Everything is written under --output-dir.
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import time
from pathlib import Path

from gym_calvin.synthetic import write_synthetic_play_dataset


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--output-dir", type=Path, default=Path("outputs/main"))
    parser.add_argument("--episodes", type=int, default=16, help="play episodes in the dataset")
    parser.add_argument("--frames-per-episode", type=int, default=60)
    parser.add_argument("--steps", type=int, default=200, help="lerobot-train steps")
    parser.add_argument("--batch-size", type=int, default=16)
    parser.add_argument("--preset", default="cpu_image")
    args = parser.parse_args(argv)

    dataset = args.output_dir / "dataset"
    train_dir = args.output_dir / "train"
    if not dataset.exists():
        print(f"writing the play dataset to {dataset}")
        write_synthetic_play_dataset(dataset, num_episodes=args.episodes, frames_per_episode=args.frames_per_episode)
    if train_dir.exists():
        shutil.rmtree(train_dir)  # our own previous run's output, never user data
    command = [
        str(Path(sys.executable).with_name("lerobot-train")),
        "--policy.type=mdt",
        f"--policy.preset={args.preset}",
        "--policy.device=cpu",
        "--policy.static_image_size=96",
        "--policy.gripper_image_size=64",
        "--dataset.repo_id=local/synthetic_play",
        f"--dataset.root={dataset.absolute()}",
        f"--steps={args.steps}",
        f"--batch_size={args.batch_size}",
        f"--save_freq={args.steps}",
        "--log_freq=20",
        "--num_workers=0",
        f"--output_dir={train_dir.absolute()}",
        "--wandb.enable=false",
    ]
    print("running:", " ".join(command))
    start = time.time()
    subprocess.run(command, check=True)
    checkpoint = train_dir / "checkpoints" / "last" / "pretrained_model"
    print(f"trained {args.steps} steps in {time.time() - start:.0f} s; checkpoint: {checkpoint}")


if __name__ == "__main__":
    main()
