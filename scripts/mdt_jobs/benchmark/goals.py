"""Training throughput of MDT's goal mechanism against loading goal frames through delta indices.

    .venv/bin/python scripts/benchmark_goals.py [--presets cpu paper_d] [--steps 6] [--device cpu]

Ours: the batch loads only the current frame; `PlayGoals` samples each goal frame by the
geometric rule from a per-frame cache next to the dataset. Baseline: LeRobot's
`observation_delta_indices` load the goal at a FIXED offset (the best it can do: one offset for
every sample and every `observation.*` key, each a further video decode per camera). Both run
the same policy's full training step (forward, backward, AdamW) in the same process; the table
gives samples/s and the ratio ours/baseline (median over steps after one warm-up step).
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path

import torch
from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata

from gym_calvin.data.synthetic import write_synthetic_play_dataset
from lerobot_mdt import MDTConfig, MDTPolicy, make_mdt_pre_post_processors
from lerobot_mdt.batch_inputs import GOAL_IMAGE, goal_key

REPO_ID = "local/synthetic_play"
BASELINE_OFFSET = 40  # frames: the mean of the code's rule (10 + w, w in [21, 50]) is about 38


def policy_config(preset: str, meta: LeRobotDatasetMetadata, device: str) -> MDTConfig:
    from lerobot.utils.feature_utils import dataset_to_policy_features

    features = dataset_to_policy_features(meta.features)
    outputs = {k: f for k, f in features.items() if k == "action"}
    inputs = {k: f for k, f in features.items() if k.startswith("observation.")}
    return MDTConfig(preset=preset, input_features=inputs, output_features=outputs, device=device, clip_pretrained=None)


def loader(root: Path, meta, config: MDTConfig, goal_offset: int | None, batch_size: int):
    fps = meta.fps
    delta = {"action": [i / fps for i in range(config.chunk_size)]}
    if goal_offset is not None:
        for key in meta.features:
            if key.startswith("observation."):
                delta[key] = [0.0, goal_offset / fps]
    dataset = LeRobotDataset(REPO_ID, root=root, delta_timestamps=delta)
    return torch.utils.data.DataLoader(dataset, batch_size=batch_size, shuffle=True, num_workers=0, drop_last=True)


def to_baseline_batch(batch: dict, policy: MDTPolicy) -> dict:
    """Split (B, 2, ...) observations into the current frame and the goal frame."""
    out = dict(batch)
    for key, value in batch.items():
        if (
            key.startswith("observation.")
            and isinstance(value, torch.Tensor)
            and value.ndim >= 2
            and not key.endswith("_is_pad")
        ):
            out[key] = value[:, 0]
            if key in policy.camera_keys and "static" in key:
                out[GOAL_IMAGE] = value[:, 1]
            elif key in policy.goals.state_keys:
                out[goal_key(key)] = value[:, 1]
    return out


def measure(policy, pre, data, steps: int, baseline: bool, device: str) -> dict:
    optimizer = torch.optim.AdamW(policy.get_optim_params(), lr=1e-4)
    policy.train()
    load_times, step_times = [], []
    iterator = iter(data)
    for _ in range(steps + 1):
        start = time.perf_counter()
        batch = next(iterator)
        loaded = time.perf_counter()
        if baseline:
            batch = to_baseline_batch(batch, policy)
        loss, _ = policy.forward(pre(batch))
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        if device == "cuda":
            torch.cuda.synchronize()
        load_times.append(loaded - start)
        step_times.append(time.perf_counter() - start)
    batch_size = data.batch_size
    return {
        "train_samples_per_s": batch_size / statistics.median(step_times[1:]),
        "load_samples_per_s": batch_size / statistics.median(load_times[1:]),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--presets", nargs="+", default=["cpu", "paper_d"])
    parser.add_argument("--steps", type=int, default=6)
    parser.add_argument("--batch-size", type=int, default=16)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--output", type=Path, default=Path("outputs/benchmark_goals.json"))
    args = parser.parse_args()

    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        root = write_synthetic_play_dataset(Path(tmp) / "play", num_episodes=8, frames_per_episode=80)
        meta = LeRobotDatasetMetadata(REPO_ID, root=root)
        for preset in args.presets:
            config = policy_config(preset, meta, args.device)
            if preset == "cpu":
                config.camera_keys = []
            ours = MDTPolicy(config, dataset_meta=meta, dataset_stats=meta.stats).to(args.device)
            pre, _ = make_mdt_pre_post_processors(config, dataset_stats=meta.stats)
            row = {
                "ours": measure(
                    ours, pre, loader(root, meta, config, None, args.batch_size), args.steps, False, args.device
                )
            }
            baseline = MDTPolicy(config, dataset_stats=meta.stats).to(args.device)
            row["delta_indices"] = measure(
                baseline,
                pre,
                loader(root, meta, config, BASELINE_OFFSET, args.batch_size),
                args.steps,
                True,
                args.device,
            )
            row["ratio_train"] = row["ours"]["train_samples_per_s"] / row["delta_indices"]["train_samples_per_s"]
            row["ratio_load"] = row["ours"]["load_samples_per_s"] / row["delta_indices"]["load_samples_per_s"]
            results[preset] = row
            print(preset, json.dumps(row, indent=1), flush=True)
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(json.dumps(results, indent=2))
    print(
        "| preset | ours train samples/s | delta-indices train samples/s | ratio | ours load/s | delta load/s | ratio |"
    )
    print("|---|---|---|---|---|---|---|")
    for preset, r in results.items():
        print(
            f"| {preset} | {r['ours']['train_samples_per_s']:.1f} | {r['delta_indices']['train_samples_per_s']:.1f} | "
            f"{r['ratio_train']:.2f}x | {r['ours']['load_samples_per_s']:.0f} | "
            f"{r['delta_indices']['load_samples_per_s']:.0f} | "
            f"{r['ratio_load']:.2f}x |"
        )


if __name__ == "__main__":
    main()
