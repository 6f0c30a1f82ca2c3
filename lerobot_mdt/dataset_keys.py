"""A dataset's keys as MDT reads them, for datasets published with other keys than LeRobot's.

The community's CALVIN datasets on the hub (docs/calvin.md, "CALVIN datasets on the hub") differ from
LeRobot's conventions in three ways that `python -m lerobot_mdt.train` resolves before LeRobot builds
the policy from the dataset's features and statistics:
- a relative `action.relative` beside an absolute `action` (Traly's layout): MDT learns the relative
  one unless `--policy.action_key=action` (CALVIN's MDT predicts rel_actions);
- keys LeRobot does not read, such as openpi's `image`, `state` and `rel_actions`: `--policy.dataset_keys`
  maps them to LeRobot's (`{"image": "observation.images.top", "state": "observation.state", ...}`);
- camera shapes written channels first under the names height, width, channels (fywang's): the
  shape is read as the frames are, (height, width, 3).
A key read under another name is chunked as that name is (`action`: the next `chunk_size` frames).
A dataset labelled with another fps than CALVIN's 30 gets a warning saying what it means.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

from lerobot.datasets.factory import resolve_delta_timestamps
from lerobot.datasets.feature_utils import check_delta_timestamps, get_delta_indices
from lerobot.processor.rename_processor import rename_stats

from .config_errors import ConfigError
from .dataset_view import DatasetView, read_items

ACTION = "action"
RELATIVE_ACTION = "action.relative"
CALVIN_FPS = 30  # CALVIN records and controls at 30 Hz
CALVIN_CAMERA_SIZES = {(200, 200), (84, 84)}  # rgb_static, rgb_gripper
CALVIN_SCENE_STATE_DIM = 24
_IS_PAD = "_is_pad"


def action_source(features: dict, action_key: str | None) -> str:
    """The dataset key MDT learns as its action."""
    if action_key is not None:
        if action_key not in features:
            raise ConfigError(f"--policy.action_key={action_key!r} is not a feature of the dataset: {sorted(features)}")
        return action_key
    return RELATIVE_ACTION if RELATIVE_ACTION in features else ACTION


@dataclass(frozen=True)
class ReadPlan:
    """How MDT reads a dataset: `renamed` {dataset key: MDT's key}, `dropped` keys it does not read
    (the action columns it does not learn, and keys a renamed one replaces)."""

    renamed: dict[str, str]
    dropped: frozenset[str]


def read_plan(features: dict, action_key: str | None, dataset_keys: dict[str, str]) -> ReadPlan:
    """How MDT reads a dataset with these features under `--policy.action_key` and `--policy.dataset_keys`."""
    unknown = sorted(set(dataset_keys) - set(features))
    if unknown:
        raise ConfigError(
            f"--policy.dataset_keys names {unknown}, which the dataset lacks; its keys: {sorted(features)} "
            "(a checkpoint brings the keys of the dataset it was trained on: --policy.dataset_keys='{}' clears them)"
        )
    targets = list(dataset_keys.values())
    twice = sorted({target for target in targets if targets.count(target) > 1})
    if twice:
        raise ConfigError(f"--policy.dataset_keys maps several keys to {twice}: {dataset_keys}")
    renamed = dict(dataset_keys)
    mapped_action = next((key for key, target in renamed.items() if target == ACTION), None)
    if mapped_action is not None and action_key is not None and action_key != mapped_action:
        raise ConfigError(
            f"--policy.action_key={action_key!r} and --policy.dataset_keys (which reads {mapped_action!r} as "
            "the action) name two actions: give one"
        )
    if mapped_action is None:
        source = action_source(features, action_key)
        if source != ACTION:
            renamed[source] = ACTION
    action = next((key for key, target in renamed.items() if target == ACTION), ACTION)
    dropped = {
        key
        for key in features
        if key not in renamed and (key in renamed.values() or (key.startswith(ACTION) and key != action))
    }
    return ReadPlan(renamed, frozenset(dropped))


def frame_shape(feature: dict) -> tuple:
    """An image feature's shape as LeRobot reads its frames, (height, width, channels): a shape
    written channels first under the names height, width, channels is turned round."""
    shape = tuple(feature["shape"])
    names = feature.get("names") or []
    if len(shape) == 3 and list(names)[-1:] in (["channel"], ["channels"]) and shape[0] == 3 and shape[2] != 3:
        return shape[1], shape[2], shape[0]
    return shape


def read_features(features: dict, plan: ReadPlan) -> dict:
    """The features under MDT's keys (`plan`), camera shapes as the frames are read."""
    read = {}
    for key, feature in features.items():
        if key in plan.dropped:
            continue
        if feature["dtype"] in ("image", "video"):
            feature = {**feature, "shape": frame_shape(feature)}
        read[plan.renamed.get(key, key)] = feature
    return read


def stored_features(meta) -> dict:
    """The features as the dataset's files hold them (`ReadMetadata` or LeRobot's own metadata)."""
    return getattr(meta, "stored_features", meta.features)


def stored_key(meta, key: str) -> str:
    """The dataset's own name of MDT's key `key`."""
    return meta.stored_key(key) if isinstance(meta, ReadMetadata) else key


def looks_like_calvin(features: dict) -> bool:
    sizes = {tuple(frame_shape(f)[:2]) for f in features.values() if f["dtype"] in ("image", "video")}
    scene_states = [f for key, f in features.items() if key == "observation.environment_state"]
    return CALVIN_CAMERA_SIZES <= sizes or any(tuple(f["shape"]) == (CALVIN_SCENE_STATE_DIM,) for f in scene_states)


def warn_if_not_calvin_fps(meta, chunk_size: int) -> None:
    if looks_like_calvin(meta.features) and meta.fps != CALVIN_FPS:
        logging.warning(
            "%s says fps=%s; CALVIN records at %d Hz. MDT's action chunk is the next %d frames whatever fps "
            "says, so it holds the same actions as on CALVIN's own data; only the timestamps (frame / fps) "
            "read %gx too long.",
            meta.repo_id,
            meta.fps,
            CALVIN_FPS,
            chunk_size,
            CALVIN_FPS / meta.fps,
        )


class ReadMetadata:
    """A dataset's metadata with `features` and `stats` under MDT's keys; the rest is the dataset's."""

    def __init__(self, meta, plan: ReadPlan):
        self._meta = meta
        self.stored_features = meta.features
        self._stored_key = {target: source for source, target in plan.renamed.items()}
        self.features = read_features(meta.features, plan)
        kept = {key: value for key, value in meta.stats.items() if key not in plan.dropped}
        self.stats = rename_stats(kept, plan.renamed)

    def stored_key(self, key: str) -> str:
        """The dataset's own name of MDT's key `key`."""
        return self._stored_key.get(key, key)

    @property
    def video_keys(self) -> list[str]:
        return [key for key, feature in self.features.items() if feature["dtype"] == "video"]

    @property
    def image_keys(self) -> list[str]:
        return [key for key, feature in self.features.items() if feature["dtype"] == "image"]

    @property
    def camera_keys(self) -> list[str]:
        return [key for key, feature in self.features.items() if feature["dtype"] in ("video", "image")]

    def __getattr__(self, name: str):
        if name == "_meta":  # not set yet (unpickling): no recursion
            raise AttributeError(name)
        return getattr(self._meta, name)


def retime(dataset, plan: ReadPlan, policy_config) -> None:
    """Gives each key `plan` renames the frame offsets of the key it becomes, on `dataset`'s reader.

    LeRobot chunks keys by their names (`action`, `observation.*`); the dataset's reader was built with
    the offsets of the names the dataset stores."""
    if not hasattr(dataset, "reader"):
        raise ConfigError(
            f"{dataset.repo_id} is read under other keys ({plan.renamed}), which needs a map-style dataset: "
            "--dataset.streaming=false"
        )
    wanted = resolve_delta_timestamps(policy_config, ReadMetadata(dataset.meta, plan)) or {}
    source_of = {target: source for source, target in plan.renamed.items()}
    timestamps = {source_of.get(key, key): value for key, value in wanted.items()}
    check_delta_timestamps(timestamps, dataset.meta.fps, dataset.tolerance_s)
    dataset.delta_timestamps = timestamps
    dataset.reader.delta_indices = get_delta_indices(timestamps, dataset.meta.fps)


class ReadKeysDataset(DatasetView):
    """A dataset whose items and metadata carry MDT's keys (`read_plan`); `retime` has given the
    renamed keys their offsets."""

    def __init__(self, dataset, plan: ReadPlan):
        super().__init__(dataset)
        self.plan = plan
        self.meta = ReadMetadata(dataset.meta, plan)

    def read(self, item: dict) -> dict:
        """A wrapped dataset's item under MDT's keys."""
        read = {}
        for key, value in item.items():
            base = key.removesuffix(_IS_PAD)
            if base not in self.plan.dropped:
                read[self.plan.renamed.get(base, base) + key[len(base) :]] = value
        return read

    def __getitems__(self, positions: list[int]) -> list[dict]:
        return [self.read(item) for item in read_items(self.dataset, positions)]


def plan_for(dataset, policy_config, warn: bool = True) -> ReadPlan | None:
    """How MDT reads `dataset` (None: as it is); `warn` logs what a CALVIN dataset's fps means."""
    if warn:
        warn_if_not_calvin_fps(dataset.meta, policy_config.chunk_size)
    features = dataset.meta.features
    plan = read_plan(features, policy_config.action_key, policy_config.dataset_keys)
    if not plan.renamed and not plan.dropped and read_features(features, plan) == features:
        return None
    return plan


def with_read_keys(dataset, policy_config, warn: bool = True):
    """`dataset` under MDT's keys (`ReadKeysDataset`), or as it is where nothing changes."""
    plan = plan_for(dataset, policy_config, warn)
    if plan is None:
        return dataset
    retime(dataset, plan, policy_config)
    return ReadKeysDataset(dataset, plan)


def unread_features_error(input_features: dict, output_features: dict, action_key, dataset_keys) -> str | None:
    """Why a policy config built from a dataset's own features (plain `lerobot-train`) would not train
    as MDT's trainer does, or None."""
    unread = set(dataset_keys) & (set(input_features) | set(output_features))
    if RELATIVE_ACTION in output_features and action_key != ACTION:
        unread.add(RELATIVE_ACTION)
    unread = sorted(unread)
    if not unread:
        return None
    return (
        f"the dataset's {unread} are read by MDT's trainer: run `python -m lerobot_mdt.train` with the same "
        "arguments (it learns action.relative where a dataset has one, and reads --policy.dataset_keys), "
        "or pass --policy.action_key=action to learn the dataset's absolute `action`"
    )
