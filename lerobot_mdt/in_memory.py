"""A state-only LeRobot dataset held in memory: frames come from NumPy arrays in the training process
instead of LeRobot's per-frame dataset reader (`python -m lerobot_mdt.train` does this for every
camera-free dataset).

Why: a state-only frame is a few hundred bytes, yet LeRobot's reader spends about as long
assembling a batch (an Arrow row per frame plus one per delta index) as a small model spends
training on it. On a 2-core machine that forces a loader process beside a one-thread trainer;
held in memory, the batch costs next to nothing and both cores can train (`--num_workers=0` with
two torch threads). RESULTS.md, "Data scale and training budget", has the measurements. Datasets
with cameras keep LeRobot's reader (videos do not fit in memory), and `lerobot-train` itself stays
the standard path.
"""

from __future__ import annotations

import numpy as np
import torch

from .dataset_view import DatasetView


class InMemoryStateDataset(DatasetView):
    """The frames of a camera-free `LeRobotDataset` as arrays, served item for item exactly as the
    dataset serves them (delta-index windows clipped to the episode, `<key>_is_pad`, `task`).

    The metadata `DatasetView` forwards (`meta`, `num_frames`, `episodes`, ...) is the wrapped dataset's."""

    def __init__(self, dataset):
        meta = dataset.meta
        if meta.camera_keys:
            raise ValueError(
                f"InMemoryStateDataset holds camera-free datasets only; {dataset.repo_id} has cameras "
                f"{meta.camera_keys}: train it with lerobot-train"
            )
        super().__init__(dataset)
        columns = dataset.hf_dataset.with_format("numpy")[:]
        self.columns = {key: np.ascontiguousarray(np.asarray(value)) for key, value in columns.items()}
        text = [key for key, value in self.columns.items() if value.dtype.kind not in "biuf"]
        if text:
            raise ValueError(
                f"InMemoryStateDataset holds numeric frame columns only; {dataset.repo_id} has {text}: "
                "train it with lerobot-train"
            )
        self.delta_indices = {key: np.asarray(d) for key, d in (dataset.reader.delta_indices or {}).items()}
        episodes = meta.episodes
        starts = np.asarray(episodes["dataset_from_index"])
        ends = np.asarray(episodes["dataset_to_index"])
        episode = self.columns["episode_index"]
        self.episode_start, self.episode_end = starts[episode], ends[episode]
        self.tasks = list(meta.tasks.index)
        # Absolute frame index -> row, for datasets restricted to some episodes.
        absolute = self.columns["index"]
        self.row_of = np.full(int(absolute.max()) + 1, -1, dtype=np.int64)
        self.row_of[absolute] = np.arange(len(absolute))

    def __getitems__(self, rows: list[int]) -> list[dict]:
        """The items at `rows`, each column gathered for the whole batch at once."""
        rows = np.asarray(rows, dtype=np.int64)
        batch = {key: value[rows] for key, value in self.columns.items() if key not in self.delta_indices}
        absolute = self.columns["index"][rows, None]
        start, end = self.episode_start[rows, None], self.episode_end[rows, None]
        for key, deltas in self.delta_indices.items():
            wanted = absolute + deltas
            batch[key] = self.columns[key][self.row_of[np.clip(wanted, start, end - 1)]]
            batch[f"{key}_is_pad"] = (wanted < start) | (wanted >= end)
        tasks = [self.tasks[int(task)] for task in self.columns["task_index"][rows]]
        return [
            {**{key: torch.from_numpy(np.asarray(value[i])) for key, value in batch.items()}, "task": task}
            for i, task in enumerate(tasks)
        ]
