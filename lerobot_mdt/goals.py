"""Goals for learning from play: every training frame gets a goal from its own episode's future.

LeRobot can only load future frames through `observation_delta_indices`, which are fixed offsets
applied to every `observation.*` key, each costing a video decode. MDT's goal offset is random
per sample, so `PlayGoals` instead samples goal frames by index inside `MDTPolicy.forward`: their raw
states from a per-frame table, their static images decoded from the dataset's own videos on demand
(goal images through a frozen tower read cached embeddings instead, `lerobot_mdt.goal_cache`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import torch
from lerobot.datasets.video_utils import decode_video_frames
from torch import Tensor

from .camera_frames import ParquetCameraFrames, is_image_camera
from .dataset_keys import stored_key

GOAL_SAMPLINGS = ("geometric", "uniform", "key_states")
VIDEO_TOLERANCE_S = 1e-4  # LeRobotDataset's default tolerance between a frame's timestamp and the video's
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


def unlabelled_task_indices(dataset_meta) -> list[int]:
    """The task_index values of a dataset's empty (unlabelled) `task` strings."""
    tasks = dataset_meta.tasks
    return [int(tasks.loc[name, "task_index"]) for name in tasks.index if not str(name).strip()]


def task_runs(task: np.ndarray, episode: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The first and last row of every run of one task index within one episode, in row order."""
    if not len(task):
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    starts = np.flatnonzero(np.r_[True, (task[1:] != task[:-1]) | (episode[1:] != episode[:-1])])
    return starts, np.r_[starts[1:], len(task)] - 1


class PlayGoals:
    """Per-frame goal inputs of a play dataset and the goal of each training sample.

    - states: the raw vectors of `state_keys` for every frame (read from the data parquet files);
    - images: camera `image_key`'s goal frames, decoded on demand from the dataset's own videos as
      LeRobotDataset decodes them (no copy of the frames);
    - "key_states" sampling takes the next key state instead (`next_key_states`);
    - language samples take the end frame of their labelled window (a run of equal non-empty
      `task` in the episode, or the window end the batch gives), unlabelled ones a sampled future
      frame, clipped at the episode end.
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
        state_columns = {stored_key(dataset_meta, key): key for key in dict.fromkeys([*state_keys, *key_state_column])}
        columns = ["index", "episode_index", "task_index", "timestamp", *state_columns]
        frames = pd.concat(
            [pd.read_parquet(path, columns=columns) for path in sorted(self.root.glob("data/**/*.parquet"))]
        ).sort_values("index")
        frames = frames.rename(columns=state_columns)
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
        self.parquet_frames = None
        if image_key is not None and is_image_camera(dataset_meta, image_key):
            self.parquet_frames = ParquetCameraFrames(dataset_meta, image_key)
        elif image_key is not None:
            self.frame_episode = frames["episode_index"].to_numpy()
            self.timestamps = frames["timestamp"].to_numpy()
            stored = stored_key(dataset_meta, image_key)
            self.video_files = [self.root / dataset_meta.get_video_file_path(ep, stored) for ep in range(len(episodes))]
            self.video_starts = np.asarray(episodes[f"videos/{stored}/from_timestamp"], dtype=np.float64)

    @staticmethod
    def _window_ends(frames: pd.DataFrame, dataset_meta) -> np.ndarray:
        """For each frame, the last frame of the run of its (non-empty) task within its episode; -1 if unlabelled."""
        empty = unlabelled_task_indices(dataset_meta)
        task = frames["task_index"].to_numpy()
        starts, lasts = task_runs(task, frames["episode_index"].to_numpy())
        run_end = np.repeat(lasts, lasts - starts + 1)
        return np.where(np.isin(task, empty), -1, run_end).astype(np.int64)

    def goal_index(
        self,
        index: Tensor,
        has_language: Tensor,
        generator: torch.Generator | None = None,
        window_end: Tensor | None = None,
    ) -> Tensor:
        """The goal frame of each sample: its window's end when labelled, else a sampled future frame.

        window_end (one per sample, -1 where none) overrides the run-of-task table for the labelled
        samples that have one: where language windows overlap, a sample's own window is not its run.
        """
        index = index.long().cpu()
        if self.key_state_goal is not None:
            goal = self.key_state_goal[index]
        else:
            offsets = goal_offsets(
                len(index), self.sampling, self.p, self.min_window, self.max_window, self.action_offset, generator
            )
            goal = torch.minimum(index + offsets, self.episode_last[index])
        ends = self.window_end[index]
        if window_end is not None:
            given = window_end.long().cpu()
            ends = torch.where(given >= 0, given, ends)
        use_window = has_language.cpu() & (ends >= 0)
        return torch.where(use_window, ends, goal)

    def goals(self, goal_index: Tensor, device: torch.device) -> dict[str, Tensor]:
        """The goal inputs at these frames: raw states, and the static image as float [0, 1] (B, C, H, W)."""
        out = {key: self.states[key][goal_index].to(device) for key in self.states}
        if self.image_key is not None:
            out[self.image_key] = self.decode_frames(goal_index).to(device)
        return out

    def decode_frames(self, index: Tensor) -> Tensor:
        """Camera `image_key`'s frames at these dataset indices, float [0, 1] (B, C, H, W): one batched
        decode per video file, at the timestamps LeRobotDataset queries for them."""
        index = index.long().cpu().numpy()
        if self.parquet_frames is not None:
            return self.parquet_frames(index).float().div_(255)
        episodes = self.frame_episode[index]
        timestamps = self.video_starts[episodes] + self.timestamps[index]
        files = [self.video_files[ep] for ep in episodes]
        out = None
        for path in dict.fromkeys(files):
            rows = [row for row, file in enumerate(files) if file == path]
            frames = decode_video_frames(path, timestamps[rows].tolist(), VIDEO_TOLERANCE_S)
            if out is None:
                out = frames.new_empty((len(index), *frames.shape[1:]))
            out[rows] = frames
        return out
