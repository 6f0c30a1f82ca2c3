"""Training throughput of MDT's goal mechanism, and its goal-image cache at CALVIN's scale.

    .venv/bin/python scripts/benchmark_goals.py [--presets cpu paper_d] [--steps 6] [--device cpu]
    .venv/bin/python scripts/benchmark_goals.py --modalities --presets code_mdt cpu_image
    .venv/bin/python scripts/benchmark_goals.py --scale-frames 512000 [--scale-image-size 32]

Default: ours against delta indices. Ours: the batch loads only the current frame; `PlayGoals`
samples each goal frame by the geometric rule (states from a per-frame table, frames decoded on
demand or a frozen tower's cached embeddings). Baseline: LeRobot's `observation_delta_indices` load
the goal at a FIXED offset (the best it can do: one offset for every sample and every
`observation.*` key, each a further video decode per camera). Both run the same policy's full
training step (forward, backward, AdamW) in the same process; the table gives samples/s and the
ratio ours/baseline (median over steps after one warm-up step).

--modalities: the same step with image goals only (`goal_modalities=vision_only`) against language
goals only, on one dataset whose every frame is labelled (the same batches), in one process.

--scale-frames: writes a dataset of that many frames with a small static camera, builds the goal
embedding cache over all of it with the tiny CLIP tower in a child process (time, disk, peak RSS),
and times the real ViT-B/16 tower (random weights, the same compute) on the first frames.
"""

from __future__ import annotations

import argparse
import json
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import av
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import torch
from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata

from gym_calvin.data.dataset import video_encoder
from gym_calvin.data.synthetic import render_point, write_synthetic_play_dataset
from lerobot_mdt import MDTConfig, MDTPolicy, make_mdt_pre_post_processors
from lerobot_mdt.batch_inputs import GOAL_IMAGE, goal_key
from lerobot_mdt.encoders import ClipImageTower
from lerobot_mdt.goal_cache import CACHE_DIR, GoalEmbeddingCache, episode_frame_chunks

from .policies import TINY_MDT

REPO_ID = "local/synthetic_play"
BASELINE_OFFSET = 40  # frames: the mean of the code's rule (10 + w, w in [21, 50]) is about 38
STATIC = "observation.images.static"
SCALE_FPS = 30


def policy_config(preset: str, meta: LeRobotDatasetMetadata, device: str, **overrides) -> MDTConfig:
    from lerobot.utils.feature_utils import dataset_to_policy_features

    features = dataset_to_policy_features(meta.features)
    outputs = {k: f for k, f in features.items() if k == "action"}
    inputs = {k: f for k, f in features.items() if k.startswith("observation.")}
    return MDTConfig(
        preset=preset,
        input_features=inputs,
        output_features=outputs,
        device=device,
        clip_pretrained="random",
        **overrides,
    )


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


def write_scale_dataset(root: Path, frames: int, episodes: int, image_size: int) -> Path:
    """A play dataset of `frames` frames (robot state, action, a static camera of image_size pixels)
    written directly: LeRobot's writer makes a two-episode template for the layout, then the data
    table, the episode table and one H.264 video (the play data's encoder settings) are written at size."""
    features = {
        "observation.state": {"dtype": "float32", "shape": (15,), "names": None},
        "action": {"dtype": "float32", "shape": (7,), "names": None},
        STATIC: {"dtype": "video", "shape": (image_size, image_size, 3), "names": ["height", "width", "channels"]},
    }
    template = LeRobotDataset.create(
        REPO_ID, fps=SCALE_FPS, features=features, root=root, use_videos=True, rgb_encoder=video_encoder()
    )
    blank = np.zeros((image_size, image_size, 3), dtype=np.uint8)
    for _ in range(2):
        for _ in range(2):
            template.add_frame(
                {
                    "observation.state": np.zeros(15, np.float32),
                    "action": np.zeros(7, np.float32),
                    STATIC: blank,
                    "task": "play",
                }
            )
        template.save_episode()
    template.finalize()
    shutil.rmtree(root / "images", ignore_errors=True)  # the writer's staging folder of frames

    per_episode = frames // episodes
    starts = np.arange(episodes) * per_episode
    lengths = np.full(episodes, per_episode)
    lengths[-1] = frames - starts[-1]
    episode_of = np.repeat(np.arange(episodes), lengths)
    frame_index = np.arange(frames) - starts[episode_of]
    rng = np.random.default_rng(0)
    data_path = next(root.glob("data/**/*.parquet"))
    schema = pq.read_schema(data_path)
    columns = {
        "observation.state": rng.normal(size=(frames, 15)).astype(np.float32),
        "action": rng.uniform(-1, 1, size=(frames, 7)).astype(np.float32),
        "timestamp": (frame_index / SCALE_FPS).astype(np.float32),
        "frame_index": frame_index,
        "episode_index": episode_of,
        "index": np.arange(frames),
        "task_index": np.zeros(frames, dtype=np.int64),
    }
    arrays = []
    for field in schema:
        values = columns[field.name]
        if values.ndim == 2:
            values = pa.FixedSizeListArray.from_arrays(pa.array(values.reshape(-1)), values.shape[1])
        arrays.append(
            pa.array(values).cast(field.type) if not isinstance(values, pa.Array) else values.cast(field.type)
        )
    pq.write_table(pa.Table.from_arrays(arrays, schema=schema), data_path)

    episodes_path = next(root.glob("meta/episodes/**/*.parquet"))
    table = pq.read_table(episodes_path).take([0] * episodes)
    ends = starts + lengths
    replaced = {
        "episode_index": np.arange(episodes),
        "length": lengths,
        "dataset_from_index": starts,
        "dataset_to_index": ends,
        f"videos/{STATIC}/from_timestamp": starts / SCALE_FPS,
        f"videos/{STATIC}/to_timestamp": ends / SCALE_FPS,
    }
    for name, values in replaced.items():
        position = table.schema.get_field_index(name)
        table = table.set_column(
            position, table.schema.field(position), pa.array(values).cast(table.schema.field(position).type)
        )
    pq.write_table(table, episodes_path)

    video_path = next(root.glob(f"videos/{STATIC}/**/*.mp4"))
    settings = video_encoder()
    with av.open(str(video_path), "w") as container:
        stream = container.add_stream(settings.vcodec, rate=SCALE_FPS)
        stream.width = stream.height = image_size
        stream.pix_fmt = settings.pix_fmt
        stream.options = {
            "g": str(settings.g),
            "crf": str(settings.crf),
            "preset": settings.preset,
            "tune": "fastdecode",
        }
        for ep in range(episodes):
            xy = rng.uniform(-0.3, 0.3, size=2)
            step = rng.choice([-1, 1], size=2) * 0.2 / lengths[ep]
            for i in range(lengths[ep]):
                image = render_point(xy + i * step, (image_size, image_size, 3))
                container.mux(stream.encode(av.VideoFrame.from_ndarray(image, format="rgb24")))
        container.mux(stream.encode())

    info_path = root / "meta" / "info.json"
    info = json.loads(info_path.read_text())
    info.update(total_episodes=episodes, total_frames=frames, splits={"train": f"0:{episodes}"})
    info_path.write_text(json.dumps(info, indent=4))
    return root


def folder_bytes(root: Path, skip: str | None = None) -> int:
    return sum(p.stat().st_size for p in root.rglob("*") if p.is_file() and (skip is None or skip not in p.parts))


def build_cache(root: Path, tower_name: str, max_frames: int | None) -> dict:
    """Build the goal cache with tower_name (all frames), or time the tower on the first max_frames."""
    meta = LeRobotDatasetMetadata(REPO_ID, root=root)
    tower = ClipImageTower(tower_name, None)
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    start = time.perf_counter()
    if max_frames is None:
        GoalEmbeddingCache(meta, STATIC, tower, tower_name)
        encoded = meta.total_frames
    else:
        encoded = 0
        with torch.inference_mode():
            for _, frames in episode_frame_chunks(meta, STATIC, min(max_frames, 256)):
                tower(frames.float().div_(255))
                encoded += len(frames)
                if encoded >= max_frames:
                    break
    seconds = time.perf_counter() - start
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return {
        "frames": encoded,
        "seconds": seconds,
        "frames_per_s": encoded / seconds,
        "rss_before_mb": before,
        "peak_rss_mb": peak,
    }


def measure_scale(args) -> dict:
    root = args.scale_root / "play"
    if not root.exists():
        start = time.perf_counter()
        write_scale_dataset(root, args.scale_frames, args.scale_episodes, args.scale_image_size)
        print(f"wrote {args.scale_frames} frames in {time.perf_counter() - start:.0f} s", flush=True)
    dataset_bytes = folder_bytes(root, skip=CACHE_DIR)

    def child(tower: str, max_frames: int | None) -> dict:
        command = [sys.executable, "-m", "mdt_jobs.benchmark.goals", "--build-cache", str(root), "--tower", tower]
        if max_frames is not None:
            command += ["--max-frames", str(max_frames)]
        out = subprocess.run(command, capture_output=True, text=True, check=True)
        return json.loads(out.stdout.strip().splitlines()[-1])

    result = {"dataset_bytes": dataset_bytes, "tiny_tower_build": child("MDT-Tiny-CLIP", None)}
    result["cache_bytes"] = folder_bytes(root / CACHE_DIR)
    result["cache_fraction_of_dataset"] = result["cache_bytes"] / dataset_bytes
    result["vit_b16_rate"] = child("ViT-B-16", args.real_tower_frames)
    result["vit_b16_cache_bytes_at_scale"] = args.scale_frames * 512 * 2
    return result


def measure_modalities(args) -> dict:
    """Image goals only against language goals only, every frame labelled: the same batches."""
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        root = write_synthetic_play_dataset(
            Path(tmp) / "play", num_episodes=8, frames_per_episode=80, labelled_window=80
        )
        meta = LeRobotDatasetMetadata(REPO_ID, root=root)
        for preset in args.presets:
            row = {}
            for modalities in ("language_only", "vision_only"):
                config = policy_config(preset, meta, "cpu", **TINY_MDT, goal_modalities=modalities)
                policy = MDTPolicy(config, dataset_meta=meta, dataset_stats=meta.stats)
                pre, _ = make_mdt_pre_post_processors(config, dataset_stats=meta.stats)
                torch.manual_seed(0)
                row[modalities] = measure(
                    policy, pre, loader(root, meta, config, None, args.batch_size), args.steps, False, "cpu"
                )
            row["ratio_train"] = row["vision_only"]["train_samples_per_s"] / row["language_only"]["train_samples_per_s"]
            results[preset] = row
            print(preset, json.dumps(row, indent=1), flush=True)
    return results


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--presets", nargs="+", default=["cpu", "paper_d"])
    parser.add_argument("--steps", type=int, default=6)
    parser.add_argument("--batch-size", type=int, default=16)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--output", type=Path, default=Path("outputs/benchmark_goals.json"))
    parser.add_argument("--modalities", action="store_true", help="image goals only against language goals only")
    parser.add_argument("--scale-frames", type=int, help="measure the goal cache on a dataset of this many frames")
    parser.add_argument("--scale-episodes", type=int, default=512)
    parser.add_argument("--scale-image-size", type=int, default=32)
    parser.add_argument("--scale-root", type=Path, default=Path("outputs/goal_cache_scale"))
    parser.add_argument("--real-tower-frames", type=int, default=1024, help="frames to time ViT-B/16 on")
    parser.add_argument("--build-cache", type=Path, help=argparse.SUPPRESS)  # the child of --scale-frames
    parser.add_argument("--tower", default="MDT-Tiny-CLIP", help=argparse.SUPPRESS)
    parser.add_argument("--max-frames", type=int, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.build_cache is not None:
        print(json.dumps(build_cache(args.build_cache, args.tower, args.max_frames)))
        return
    if args.scale_frames is not None or args.modalities:
        results = measure_scale(args) if args.scale_frames is not None else measure_modalities(args)
        args.output.parent.mkdir(parents=True, exist_ok=True)
        args.output.write_text(json.dumps(results, indent=2))
        print(json.dumps(results, indent=2))
        return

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
