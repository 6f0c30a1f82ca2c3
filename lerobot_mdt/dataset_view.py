"""The base of MDT's dataset wrappers: a view of a LeRobot dataset that changes its items only."""

from __future__ import annotations

from abc import ABC, abstractmethod

from torch.utils.data import Dataset, IterableDataset

from .config_errors import ConfigError


class Forwarded:
    """A view's attribute that is its wrapped dataset's (an instance attribute of the view overrides it)."""

    def __set_name__(self, owner, name: str):
        self.name = name

    def __get__(self, view, owner=None):
        if view is None:
            return self
        return getattr(view.dataset, self.name)


def read_items(dataset, positions: list[int]) -> list[dict]:
    """The items at `positions`, read in one batch where the dataset can (`__getitems__`)."""
    getitems = getattr(dataset, "__getitems__", None)
    return getitems(list(positions)) if getitems is not None else [dataset[p] for p in positions]


class DatasetView(Dataset, ABC):
    """A wrapped dataset whose items are the view's own and whose length and metadata are the dataset's.

    A subclass serves its items in `__getitems__` (torch's DataLoader reads a batch through it when a
    dataset has it, as LeRobotDataset does) and `__getitem__` is one position of it, so both give the
    same items. The dataset's other attributes are forwarded by name, not by a blanket `__getattr__`,
    so that no item-reading method of the dataset can answer for the view: these are what lerobot-train,
    its EpisodeAwareSampler, held-out eval split and score loading, and MDT's wrappers read."""

    meta = Forwarded()
    episodes = Forwarded()
    num_frames = Forwarded()
    num_episodes = Forwarded()
    absolute_to_relative_idx = Forwarded()
    hf_dataset = Forwarded()  # frame columns, not items: lerobot-train subsamples an eval split by task_index
    image_transforms = Forwarded()
    repo_id = Forwarded()
    root = Forwarded()
    revision = Forwarded()
    fps = Forwarded()

    def __init__(self, dataset):
        if isinstance(dataset, IterableDataset):
            raise ConfigError(
                f"MDT's dataset views read frames by position, which a {type(dataset).__name__} does not "
                "serve: train with --dataset.streaming=false"
            )
        self.dataset = dataset

    @property
    def features(self) -> dict:
        return self.meta.features

    def __len__(self) -> int:
        return len(self.dataset)

    def __getitem__(self, position: int) -> dict:
        return self.__getitems__([position])[0]

    @abstractmethod
    def __getitems__(self, positions: list[int]) -> list[dict]:
        """The view's items at these positions, in order."""
