"""Goals for learning from play: every training frame gets a goal from its own episode's future.

LeRobot can only load future frames through `observation_delta_indices`, which are fixed offsets
applied to every `observation.*` key, each costing a video decode. MDT's goal offset is random
per sample, so `PlayGoals` instead keeps, next to the dataset, a per-frame table of what a goal
encoder needs (the raw states, and the static camera's frames in a uint8 memmap decoded once),
and samples goal frames by index inside `MDTPolicy.forward`.
"""

from __future__ import annotations

import hashlib
import json
import logging
from pathlib import Path

import numpy as np
import pandas as pd
import torch
from torch import Tensor
from tqdm import tqdm

GOAL_SAMPLINGS = ("geometric", "uniform", "key_states")
CACHE_DIR = ".mdt_goal_cache"  # inside the dataset root; never part of a checkpoint
KEY_STATE_STOP_SPEED = 1e-3  # m per frame (3 cm/s at 30 Hz): below it the tool counts as stopped (ours)
TCP_XYZ = slice(0, 3)  # tool position in robot_obs / observation.state (docs/calvin.md)
GRIPPER_ACTION = 14  # last gripper command in robot_obs (docs/calvin.md)


def goal_offsets(
    n: int,
    sampling: str = "geometric",
    p: float = 0.1,
    min_window: int = 21,
    max_window: int = 50,
    action_offset: int = 10,
    generator: torch.Generator | None = None,
) -> Tensor:
    """Frames from a sample to its goal (docs/mdt.md, the code's rule): action_offset + w with
    w = 1 + Geometric(p) (trials to the first success, so w >= 2) restricted to [min_window, max_window].

    The restriction is drawn exactly by inverse CDF, which has the same law as rejection sampling.
    "uniform" draws w uniformly in [min_window, max_window] (the paper's ablation).
    """
    if sampling not in ("geometric", "uniform"):
        raise ValueError(f"goal_offsets draws 'geometric' or 'uniform' offsets, got {sampling!r}")
    if not 2 <= min_window <= max_window:
        raise ValueError(f"need 2 <= min_window ({min_window}) <= max_window ({max_window})")
    u = torch.rand(n, generator=generator, dtype=torch.float64)
    if sampling == "uniform":
        w = min_window + torch.floor(u * (max_window - min_window + 1))
    else:
        # P(w = k) ∝ (1 - p)^(k - 2); with q = 1 - p, P(w >= k | w >= m) = q^(k - m).
        q = 1.0 - p
        span = max_window - min_window + 1
        tail = 1.0 - u * (1.0 - q**span)  # uniform on (q^span, 1]
        w = min_window + torch.floor(torch.log(tail) / np.log(q)).clamp(max=span - 1)
    return (action_offset + w).long()


def next_key_states(robot_obs: np.ndarray, episode_last: np.ndarray, min_offset: int) -> np.ndarray:
    """The paper's key-state goals (its Alg. 3, after RLBench's key-point detection): for each frame,
    the first key frame at least min_offset frames ahead in its episode (else the episode's last
    frame). Key frames: the gripper command changes, or the tool stops after moving."""
    n = len(robot_obs)
    speed = np.zeros(n)
    speed[1:] = np.linalg.norm(np.diff(robot_obs[:, TCP_XYZ], axis=0), axis=1)
    gripper = np.sign(robot_obs[:, GRIPPER_ACTION])
    key = np.zeros(n, dtype=bool)
    key[1:] = (gripper[1:] != gripper[:-1]) | (
        (speed[1:] < KEY_STATE_STOP_SPEED) & (speed[:-1] >= KEY_STATE_STOP_SPEED)
    )
    key[episode_last] = True
    first_key_from = np.empty(n, dtype=np.int64)
    upcoming = n - 1
    for i in range(n - 1, -1, -1):
        if key[i]:
            upcoming = i
        first_key_from[i] = upcoming
    target = np.minimum(np.arange(n) + min_offset, episode_last)
    return first_key_from[target]


def dataset_fingerprint(root: Path) -> str:
    """Changes whenever the dataset's frames or episodes change (sizes and mtimes of its files)."""
    digest = hashlib.sha256()
    for path in sorted(
        [*root.glob("data/**/*.parquet"), *root.glob("meta/episodes/**/*.parquet"), *root.glob("videos/**/*.mp4")]
    ):
        stat = path.stat()
        digest.update(f"{path.relative_to(root)}:{stat.st_size}:{stat.st_mtime_ns}".encode())
    return digest.hexdigest()[:16]


class PlayGoals:
    """Per-frame goal inputs of a play dataset and the goal of each training sample.

    - states: the raw vectors of `state_keys` for every frame (read from the data parquet files);
    - images: the static camera's frames, decoded once into `<root>/.mdt_goal_cache/` (rebuilt when
      the dataset's fingerprint changes);
    - "key_states" sampling takes the next key state instead (`next_key_states`);
    - language samples take the end frame of their labelled window (a run of equal non-empty
      `task` in the episode), unlabelled ones a sampled future frame, clipped at the episode end.
    """

    def __init__(
        self,
        dataset_meta,
        state_keys: list[str],
        image_key: str | None,
        sampling: str = "geometric",
        p: float = 0.1,
        min_window: int = 21,
        max_window: int = 50,
        action_offset: int = 10,
    ):
        self.root = Path(dataset_meta.root)
        self.sampling, self.p = sampling, p
        self.min_window, self.max_window, self.action_offset = min_window, max_window, action_offset
        key_state_column = ["observation.state"] if sampling == "key_states" else []
        columns = ["index", "episode_index", "task_index", *dict.fromkeys([*state_keys, *key_state_column])]
        frames = pd.concat(
            [pd.read_parquet(path, columns=columns) for path in sorted(self.root.glob("data/**/*.parquet"))]
        ).sort_values("index")
        if not np.array_equal(frames["index"].to_numpy(), np.arange(len(frames))):
            raise ValueError(f"dataset at {self.root} does not have contiguous frame indices 0..N-1")
        self.num_frames = len(frames)
        self.states = {k: torch.from_numpy(np.stack(frames[k].to_numpy()).astype(np.float32)) for k in state_keys}
        episodes = dataset_meta.episodes
        ends = np.empty(self.num_frames, dtype=np.int64)
        for start, stop in zip(episodes["dataset_from_index"], episodes["dataset_to_index"], strict=True):
            ends[start:stop] = stop - 1
        self.episode_last = torch.from_numpy(ends)
        self.key_state_goal = None
        if sampling == "key_states":
            robot_obs = np.stack(frames["observation.state"].to_numpy()).astype(np.float32)
            self.key_state_goal = torch.from_numpy(next_key_states(robot_obs, ends, action_offset))
        self.window_end = torch.from_numpy(self._window_ends(frames, dataset_meta))
        self.image_key = image_key
        self.images = self._image_cache(dataset_meta, image_key) if image_key else None

    @staticmethod
    def _window_ends(frames: pd.DataFrame, dataset_meta) -> np.ndarray:
        """For each frame, the last frame of the run of its (non-empty) task within its episode; -1 if unlabelled."""
        tasks = dataset_meta.tasks
        empty = {int(tasks.loc[name, "task_index"]) for name in tasks.index if not str(name).strip()}
        task = frames["task_index"].to_numpy()
        episode = frames["episode_index"].to_numpy()
        ends = np.full(len(frames), -1, dtype=np.int64)
        run_end = len(frames) - 1
        for i in range(len(frames) - 1, -1, -1):
            if i == len(frames) - 1 or task[i + 1] != task[i] or episode[i + 1] != episode[i]:
                run_end = i
            if int(task[i]) not in empty:
                ends[i] = run_end
        return ends

    def _image_cache(self, dataset_meta, key: str) -> np.ndarray:
        cache = self.root / CACHE_DIR
        fingerprint = dataset_fingerprint(self.root)
        frames_path, manifest_path = cache / f"{key}.npy", cache / f"{key}.json"
        if manifest_path.exists() and json.loads(manifest_path.read_text()).get("fingerprint") == fingerprint:
            return np.load(frames_path, mmap_mode="r")
        h, w, c = dataset_meta.features[key]["shape"]
        cache.mkdir(exist_ok=True)
        partial = cache / f"{key}.partial.npy"
        out = np.lib.format.open_memmap(partial, mode="w+", dtype=np.uint8, shape=(self.num_frames, h, w, c))
        self._decode_into(dataset_meta, key, out)
        out.flush()
        del out
        partial.replace(frames_path)
        manifest_path.write_text(json.dumps({"fingerprint": fingerprint, "frames": self.num_frames}))
        return np.load(frames_path, mmap_mode="r")

    def _decode_into(self, dataset_meta, key: str, out: np.ndarray) -> None:
        from torchcodec.decoders import VideoDecoder

        episodes = dataset_meta.episodes
        fps = dataset_meta.fps
        decoders: dict[Path, VideoDecoder] = {}
        for ep in tqdm(range(len(episodes)), desc=f"MDT goal cache: decoding {key}", unit="episode"):
            row = episodes[ep]
            path = self.root / dataset_meta.get_video_file_path(ep, key)
            decoder = decoders.setdefault(path, VideoDecoder(str(path)))
            first = round(row[f"videos/{key}/from_timestamp"] * fps)
            n = row["dataset_to_index"] - row["dataset_from_index"]
            frames = decoder.get_frames_in_range(first, first + n).data  # (n, C, H, W) uint8
            out[row["dataset_from_index"] : row["dataset_to_index"]] = frames.permute(0, 2, 3, 1).numpy()
            logging.debug("decoded episode %d of %s", ep, key)

    def goal_index(self, index: Tensor, has_language: Tensor, generator: torch.Generator | None = None) -> Tensor:
        """The goal frame of each sample: its window's end when labelled, else a sampled future frame."""
        index = index.long().cpu()
        if self.key_state_goal is not None:
            goal = self.key_state_goal[index]
        else:
            offsets = goal_offsets(
                len(index), self.sampling, self.p, self.min_window, self.max_window, self.action_offset, generator
            )
            goal = torch.minimum(index + offsets, self.episode_last[index])
        window_end = self.window_end[index]
        use_window = has_language.cpu() & (window_end >= 0)
        return torch.where(use_window, window_end, goal)

    def goals(self, goal_index: Tensor, device: torch.device) -> dict[str, Tensor]:
        """The goal inputs at these frames: raw states, and the static image as float [0, 1] (B, C, H, W)."""
        out = {key: self.states[key][goal_index].to(device) for key in self.states}
        if self.images is not None:
            frames = torch.from_numpy(np.ascontiguousarray(self.images[goal_index.numpy()]))
            out[self.image_key] = frames.to(device).permute(0, 3, 1, 2).float().div_(255)
        return out
