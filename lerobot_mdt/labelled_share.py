"""Training frames with MDT's share of language goals, for LeRobot's own sampler and loop.

In play data only a small share of the frames carries an instruction (CALVIN: about one language
window per 100 frames). MDT's code trains every step on a language half and an image-goal half of the
batch (docs/mdt.md, "Goals from play"); drawing frames uniformly would instead give the language pass a
handful of samples per batch, a number that changes from step to step. `LabelledShareDataset` keeps
the dataset's length and frame positions, so that `lerobot-train`'s `EpisodeAwareSampler`, resume and
multi-process sharding work unchanged, and turns a fixed share of those positions into language slots:
a language slot serves a labelled sample drawn uniformly (the frame, one of its windows' sentences and
that window's last frame, the sample's goal frame), every other position serves its own frame with an
empty `task`, for the goal-frame pass. Overlapping windows are separate samples: the same frame under
two sentences is two samples.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import torch

from .batch_inputs import GOAL_WINDOW_END, TASK
from .dataset_view import DatasetView, read_items
from .goals import task_runs

# Every window of a play dataset, global frame indices, end inclusive (the gym_calvin play-data schema:
# written by its generator and by the CALVIN converter, which keeps CALVIN's overlapping windows).
LANGUAGE_ANNOTATIONS = Path("meta") / "language_annotations.parquet"
# Language slots are the positions i with frac(i * GOLDEN) < share: spread evenly over the index
# range, so that every stretch of frames (and so every shuffled batch) holds close to the share.
GOLDEN = (np.sqrt(5.0) - 1.0) / 2.0


def labelled_windows(root: Path) -> pd.DataFrame:
    """(start_index, end_index, sentence) of every labelled window: the annotation file's when the
    dataset has one, else the runs of one non-empty `task` within an episode."""
    path = root / LANGUAGE_ANNOTATIONS
    if path.is_file():
        windows = pd.read_parquet(path, columns=["start_index", "end_index", "sentence"])
        return windows[windows["sentence"].str.strip() != ""].reset_index(drop=True)
    frames = pd.concat(
        [
            pd.read_parquet(p, columns=["index", "episode_index", "task_index"])
            for p in sorted(root.glob("data/**/*.parquet"))
        ]
    ).sort_values("index")
    tasks = pd.read_parquet(root / "meta" / "tasks.parquet")
    sentence_of = {int(i): str(name) for name, i in zip(tasks.index, tasks["task_index"], strict=True)}
    task, index = frames["task_index"].to_numpy(), frames["index"].to_numpy()
    starts, ends = task_runs(task, frames["episode_index"].to_numpy())
    sentences = [sentence_of[int(task[s])] for s in starts]
    windows = pd.DataFrame({"start_index": index[starts], "end_index": index[ends], "sentence": sentences})
    return windows[windows["sentence"].str.strip() != ""].reset_index(drop=True)


def selected_windows(windows: pd.DataFrame, dataset) -> pd.DataFrame:
    """The windows in the episodes `dataset` holds (`--dataset.episodes`, an eval split), all where
    it holds every episode; a window lies within one episode."""
    episodes = getattr(dataset, "episodes", None)
    if episodes is None:
        return windows
    starts = np.asarray(dataset.meta.episodes["dataset_from_index"])
    episode_of = np.searchsorted(starts, windows["start_index"].to_numpy(), side="right") - 1
    return windows[np.isin(episode_of, np.asarray(episodes))].reset_index(drop=True)


class LabelledShareDataset(DatasetView):
    """A LeRobot dataset whose positions serve language samples at `language_share` (1.0: every
    position, for language_only training) and their own frames, unlabelled, elsewhere.

    Each item is the wrapped dataset's item of that frame, with `task` set to the sample's sentence
    (or "") and `GOAL_WINDOW_END` to its window's last frame (or -1), read in one batch from the
    wrapped dataset; the metadata `DatasetView` forwards (`meta`, `episodes`, ...) is the wrapped dataset's."""

    def __init__(self, dataset, language_share: float):
        if not 0 < language_share <= 1:
            raise ValueError(f"language_share must be in (0, 1], got {language_share}")
        super().__init__(dataset)
        self.language_share = language_share
        windows = selected_windows(labelled_windows(Path(dataset.meta.root)), dataset)
        lengths = (windows["end_index"] - windows["start_index"] + 1).to_numpy()
        if not len(windows) or lengths.min() < 1:
            raise ValueError(
                f"{dataset.meta.root} has no labelled frames (every `task` is empty), so there is nothing to "
                "train language goals on: label some windows, or train with --policy.goal_modalities=vision_only"
            )
        self.num_windows = len(windows)
        self.sample_frame = np.concatenate(
            [np.arange(s, e + 1) for s, e in zip(windows["start_index"], windows["end_index"], strict=True)]
        )
        self.sample_window = np.repeat(np.arange(len(windows)), lengths)
        self.window_end = windows["end_index"].to_numpy()
        self.window_sentence = windows["sentence"].tolist()
        self.row_of = getattr(dataset, "absolute_to_relative_idx", None)

    @property
    def num_samples(self) -> int:
        """Labelled samples: one per frame and window covering it."""
        return len(self.sample_frame)

    def is_language_slot(self, position: int) -> bool:
        return self.language_share >= 1 or (position * GOLDEN) % 1.0 < self.language_share

    def sample_at(self, position: int) -> tuple[int, str, int]:
        """(the wrapped dataset's row, the sentence, the goal frame) that `position` serves."""
        if not self.is_language_slot(position):
            return position, "", -1
        # Drawn with torch's generator: the training seed in the main process, and in each loader
        # worker the seed PyTorch gives it.
        sample = int(torch.randint(self.num_samples, ()))
        frame, window = int(self.sample_frame[sample]), int(self.sample_window[sample])
        row = frame if self.row_of is None else int(self.row_of[frame])
        return row, self.window_sentence[window], int(self.window_end[window])

    def __getitems__(self, positions: list[int]) -> list[dict]:
        samples = [self.sample_at(position) for position in positions]
        items = []
        for item, (_, sentence, end) in zip(read_items(self.dataset, [s[0] for s in samples]), samples, strict=True):
            item = dict(item)
            item[TASK], item[GOAL_WINDOW_END] = sentence, torch.tensor(end)
            items.append(item)
        return items
