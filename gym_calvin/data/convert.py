"""Conversion of a split of the real CALVIN dataset to a gym_calvin play dataset (LeRobotDataset v3).

Each contiguous segment of `ep_start_end_ids.npy` becomes one LeRobot episode; the windows of
`lang_annotations/auto_lang_ann.npy` become the sparse language of `gym_calvin.data.dataset`. The blocks of
`scene_obs` are reordered to red, blue, pink using `scene_info.npy`. Splits without that file
(validation) were all recorded in env D; `scene` forces one env for every frame, e.g. for downloads
of task_D_D whose scene_info.npy names `calvin_scene_A` (scene A orders its blocks pink, blue, red and
D red, blue, pink, so that file swaps red and pink). A scene_info.npy that disagrees with `scene` or
with the scenes the split's folder names allow (task_ABC_D/training: A, B, C; any validation split
and calvin_debug_dataset: D) is logged as a warning. Frames stream one at a time, so
memory stays bounded by one episode's vectors (plus its depth maps with `depth`, ~190 kB a frame).
The command line is `scripts/convert_calvin.py`.
"""

from __future__ import annotations

import logging
import re
import time
import zipfile
import zlib
from collections import Counter
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from gym_calvin.data.dataset import (
    ABSOLUTE_ACTION,
    ACTION,
    ENVIRONMENT_STATE,
    GRIPPER_DEPTH,
    GRIPPER_IMAGE,
    STATE,
    STATIC_DEPTH,
    STATIC_IMAGE,
    LanguageWindow,
    PlayDatasetWriter,
)
from gym_calvin.sim.assets import SCENES, block_order
from gym_calvin.sim.scene_obs import to_rgb_order

# File names of a CALVIN split (mees/calvin dataset/README.md).
EP_START_END_IDS = "ep_start_end_ids.npy"
EP_LENS = "ep_lens.npy"
SCENE_INFO = "scene_info.npy"
LANG_ANNOTATIONS = Path("lang_annotations") / "auto_lang_ann.npy"
SCENE_INFO_KEY = re.compile(r"calvin_scene_([A-Z])")  # keys like "calvin_scene_A"
SPLIT_WITHOUT_SCENE_INFO = "D"  # CALVIN's validation splits are recorded in env D only
# Dataset folders: task_<training scenes>_<validation scene>, e.g. task_ABC_D; the debug dataset is env D's.
DATASET_NAME = re.compile(rf"task_([{''.join(SCENES)}]+)_([{''.join(SCENES)}])")
DEBUG_DATASET = "calvin_debug_dataset"
TRAINING, VALIDATION = "training", "validation"

# The npz key of each feature and the shape CALVIN stores it with (docs/calvin.md, dataset layout).
FEATURE_SOURCES = {
    STATE: ("robot_obs", (15,)),
    ENVIRONMENT_STATE: ("scene_obs", (24,)),
    ACTION: ("rel_actions", (7,)),
    ABSOLUTE_ACTION: ("actions", (7,)),
    STATIC_IMAGE: ("rgb_static", (200, 200, 3)),
    GRIPPER_IMAGE: ("rgb_gripper", (84, 84, 3)),
    STATIC_DEPTH: ("depth_static", (200, 200)),
    GRIPPER_DEPTH: ("depth_gripper", (84, 84)),
}
DEPTH_FEATURES = (STATIC_DEPTH, GRIPPER_DEPTH)


def frame_path(split_dir: Path, frame_id: int) -> Path:
    """CALVIN stores frame `frame_id` as episode_XXXXXXX.npz (7-digit global id)."""
    return split_dir / f"episode_{frame_id:07d}.npz"


@dataclass(frozen=True)
class Segment:
    """A contiguous recording, CALVIN frame ids `start`..`end` inclusive, all in one scene."""

    start: int
    end: int
    scene: str

    @property
    def num_frames(self) -> int:
        return self.end - self.start + 1


@dataclass(frozen=True)
class CalvinWindow:
    """A labelled window of auto_lang_ann.npy, in CALVIN frame ids (end inclusive)."""

    start: int
    end: int
    task_name: str
    sentence: str


@dataclass
class ConversionSummary:
    episodes: int = 0
    frames: int = 0
    windows: int = 0
    labelled_frames: int = 0
    frames_per_scene: Counter = field(default_factory=Counter)
    seconds: float = 0.0

    def __str__(self) -> str:
        labelled = self.labelled_frames / self.frames if self.frames else 0.0
        scenes = ", ".join(f"{scene}: {n}" for scene, n in sorted(self.frames_per_scene.items()))
        return (
            f"episodes {self.episodes}, frames {self.frames}, windows {self.windows}, "
            f"labelled {labelled:.1%}, frames per scene ({scenes}), "
            f"{self.seconds:.0f} s ({self.frames / max(self.seconds, 1e-9):.1f} frames/s)"
        )


def _load_npy(split_dir: Path, name: str | Path, allow_pickle: bool = False):
    """The split's file `name` (a path inside the split)."""
    path = split_dir / name
    if not path.is_file():
        raise FileNotFoundError(f"{path} not found; is {split_dir} a CALVIN split directory?")
    try:
        return np.load(path, allow_pickle=allow_pickle)
    except (OSError, ValueError, EOFError) as exc:
        raise ValueError(f"{path} cannot be read: {exc}") from exc


def load_scene_ranges(split_dir: Path) -> dict[str, tuple[int, int]] | None:
    """scene_info.npy as {scene letter: (first id, last id)}, or None where the split has none."""
    path = split_dir / SCENE_INFO
    if not path.exists():
        return None
    raw = _load_npy(split_dir, SCENE_INFO, allow_pickle=True)
    info = raw.item() if raw.shape == () else None
    if not isinstance(info, dict):
        raise ValueError(f"{path} should hold a dict like {{'calvin_scene_A': [first, last]}}")
    ranges = {}
    for key, bounds in info.items():
        match = SCENE_INFO_KEY.fullmatch(str(key))
        if match is None or match.group(1) not in SCENES:
            raise ValueError(f"{path}: unknown scene {key!r}; expected calvin_scene_ followed by one of {SCENES}")
        first, last = (int(v) for v in np.asarray(bounds).reshape(-1))
        ranges[match.group(1)] = (first, last)
    return ranges


def scenes_of_split_name(split_dir: Path) -> frozenset[str] | None:
    """The scenes a split's folder names allow (task_ABC_D/training: A, B, C), or None for other names."""
    split_dir = split_dir.resolve()
    split, dataset = split_dir.name, split_dir.parent.name
    if split not in (TRAINING, VALIDATION):
        return None
    if dataset == DEBUG_DATASET:
        return frozenset(SPLIT_WITHOUT_SCENE_INFO)
    match = DATASET_NAME.fullmatch(dataset)
    if match is None:
        return None
    return frozenset(match.group(1) if split == TRAINING else match.group(2))


def warn_if_scene_info_disagrees(split_dir: Path, scene: str | None) -> None:
    """One warning where scene_info.npy names other scenes than `scene` or than the split's name allows."""
    ranges = load_scene_ranges(split_dir)
    if ranges is None:
        return
    named = frozenset(ranges)
    involved = set(named)
    disagreements = []
    if scene is not None and named != {scene}:
        disagreements.append(f"--scene is {scene}")
        involved.add(scene)
    allowed = scenes_of_split_name(split_dir)
    if allowed is not None and not named <= allowed:
        resolved = split_dir.resolve()
        disagreements.append(f"{resolved.parent.name}/{resolved.name} holds scene {', '.join(sorted(allowed))}")
        involved |= allowed
    if not disagreements:
        return
    orders = "; ".join(f"{name}: {', '.join(block_order(name))}" for name in sorted(involved))
    choice = f"as scene {scene}" if scene is not None else "by scene_info.npy (--scene overrides it)"
    logging.warning(
        "%s names scene %s but %s. The blocks' order in scene_obs differs by scene (%s), so a wrong scene "
        "swaps blocks in environment_state. Converting %s.",
        split_dir / SCENE_INFO,
        ", ".join(sorted(named)),
        " and ".join(disagreements),
        orders,
        choice,
    )


def load_segments(split_dir: Path, scene: str | None = None) -> list[Segment]:
    """The split's recordings in frame order, each with the scene it was recorded in.

    `scene` forces one scene for every segment; otherwise scene_info.npy decides, or env D where
    the split has none.
    """
    path = split_dir / EP_START_END_IDS
    ids = np.asarray(_load_npy(split_dir, EP_START_END_IDS))
    if ids.ndim != 2 or ids.shape[1] != 2 or len(ids) == 0 or not np.issubdtype(ids.dtype, np.integer):
        raise ValueError(f"{path} should hold (K, 2) integer [start, end] ids, got {ids.dtype} {ids.shape}")
    ids = ids[np.argsort(ids[:, 0], kind="stable")]
    if np.any(ids[:, 1] < ids[:, 0]) or np.any(ids[1:, 0] <= ids[:-1, 1]):
        raise ValueError(f"{path} holds empty or overlapping segments")
    lens_path = split_dir / EP_LENS
    if lens_path.exists():
        lens = np.sort(np.asarray(_load_npy(split_dir, EP_LENS)).reshape(-1))
        if not np.array_equal(lens, np.sort(ids[:, 1] - ids[:, 0] + 1)):
            raise ValueError(f"{lens_path} does not match the segment lengths of {path}")
    ranges = None if scene is not None else load_scene_ranges(split_dir)
    segments = []
    for start, end in ids.tolist():
        if scene is not None:
            segment_scene = scene
        elif ranges is None:
            segment_scene = SPLIT_WITHOUT_SCENE_INFO
        else:
            covering = [name for name, (first, last) in ranges.items() if first <= start and end <= last]
            if len(covering) != 1:
                raise ValueError(
                    f"{split_dir / SCENE_INFO}: segment [{start}, {end}] of {path} lies in no single scene"
                )
            segment_scene = covering[0]
        segments.append(Segment(start, end, segment_scene))
    return segments


def load_windows(split_dir: Path) -> list[CalvinWindow]:
    """The labelled windows of lang_annotations/auto_lang_ann.npy (embeddings are not kept)."""
    path = split_dir / LANG_ANNOTATIONS
    raw = _load_npy(split_dir, LANG_ANNOTATIONS, allow_pickle=True)
    try:
        annotations = raw.item()
        sentences = annotations["language"]["ann"]
        task_names = annotations["language"]["task"]
        bounds = annotations["info"]["indx"]
    except (ValueError, KeyError, TypeError) as exc:
        raise ValueError(
            f"{path} should hold {{'language': {{'ann', 'task'}}, 'info': {{'indx'}}}}; missing {exc}"
        ) from exc
    if not len(sentences) == len(task_names) == len(bounds):
        raise ValueError(f"{path}: 'ann', 'task' and 'indx' differ in length")
    return [
        CalvinWindow(int(start), int(end), str(task), str(sentence))
        for (start, end), task, sentence in zip(bounds, task_names, sentences, strict=True)
    ]


def windows_by_segment(
    windows: list[CalvinWindow], segments: list[Segment], split_dir: Path
) -> list[list[LanguageWindow]]:
    """Each segment's windows, in frame indices of the episode the segment becomes."""
    starts = np.array([segment.start for segment in segments])
    per_segment: list[list[LanguageWindow]] = [[] for _ in segments]
    for window in windows:
        k = int(np.searchsorted(starts, window.start, side="right")) - 1
        if k < 0 or not window.start <= window.end <= segments[k].end:
            raise ValueError(
                f"{split_dir / LANG_ANNOTATIONS}: window [{window.start}, {window.end}] ({window.task_name}) "
                f"does not lie within one segment of {split_dir / EP_START_END_IDS}"
            )
        offset = segments[k].start
        per_segment[k].append(
            LanguageWindow(window.start - offset, window.end - offset, window.task_name, window.sentence)
        )
    return per_segment


def check_frames_exist(split_dir: Path, frame_ids: Iterable[int], listed_in: Path) -> None:
    """Every frame file of `frame_ids` is in the split (one directory listing); else an error naming
    the missing files and the file `listed_in` that lists them."""
    present = {entry.name for entry in split_dir.iterdir()}
    missing = [frame_id for frame_id in frame_ids if frame_path(split_dir, frame_id).name not in present]
    if missing:
        shown = ", ".join(frame_path(split_dir, frame_id).name for frame_id in missing[:5])
        more = ", ..." if len(missing) > 5 else ""
        raise FileNotFoundError(f"{len(missing)} frames listed in {listed_in} are missing: {shown}{more}")


def read_frame(path: Path, scene: str, depth: bool) -> dict[str, np.ndarray]:
    """One CALVIN frame as a play-dataset frame, checked key by key."""
    keys = [key for key in FEATURE_SOURCES if depth or key not in DEPTH_FEATURES]
    sources = [FEATURE_SOURCES[key][0] for key in keys]
    try:
        with np.load(path) as npz:
            arrays = {source: npz[source] for source in sources if source in npz.files}
    except (OSError, EOFError, ValueError, zipfile.BadZipFile, zlib.error) as exc:
        raise ValueError(f"{path} is truncated or corrupt: {exc}") from exc
    frame = {}
    for key in keys:
        source, shape = FEATURE_SOURCES[key]
        if source not in arrays:
            raise ValueError(f"{path}: key '{source}' is missing")
        value = arrays[source]
        if value.shape != shape:
            raise ValueError(f"{path}: key '{source}' has shape {value.shape}, expected {shape}")
        is_image = len(shape) == 3
        if not np.issubdtype(value.dtype, np.uint8 if is_image else np.floating):
            expected = "uint8" if is_image else "float32 or float64"
            raise ValueError(f"{path}: key '{source}' has dtype {value.dtype}, expected {expected}")
        if not is_image and not np.all(np.isfinite(value)):
            raise ValueError(f"{path}: key '{source}' contains NaN or inf values")
        frame[key] = value
    frame[ENVIRONMENT_STATE] = to_rgb_order(frame[ENVIRONMENT_STATE], scene)
    return frame


def convert(
    input_dir: str | Path,
    output_root: str | Path,
    repo_id: str,
    *,
    depth: bool = False,
    max_episodes: int | None = None,
    overwrite: bool = False,
    scene: str | None = None,
    action_mode: str = "relative",
) -> ConversionSummary:
    """Convert the CALVIN split at `input_dir` into a play dataset at `output_root`.

    All metadata is checked before the first frame is read; `output_root` only appears once the
    dataset is complete. `action_mode` chooses the `action` column: CALVIN's rel_actions, or its
    absolute `actions` in that mode's form (`PlayDatasetWriter`).
    """
    split_dir = Path(input_dir)
    if not split_dir.is_dir():
        raise FileNotFoundError(f"{split_dir} is not a directory")
    if scene is not None and scene not in SCENES:
        raise ValueError(f"unknown scene {scene!r}; expected one of {SCENES}")
    if max_episodes is not None and max_episodes < 1:
        raise ValueError(f"max_episodes must be at least 1, got {max_episodes}")
    warn_if_scene_info_disagrees(split_dir, scene)
    all_segments = load_segments(split_dir, scene)
    windows = windows_by_segment(load_windows(split_dir), all_segments, split_dir)
    segments = all_segments[:max_episodes]
    segment_ids = (frame_id for segment in segments for frame_id in range(segment.start, segment.end + 1))
    check_frames_exist(split_dir, segment_ids, split_dir / EP_START_END_IDS)

    summary = ConversionSummary()
    began = time.perf_counter()
    total = sum(segment.num_frames for segment in segments)
    with (
        PlayDatasetWriter(
            output_root, repo_id, cameras=True, depth=depth, action_mode=action_mode, overwrite=overwrite
        ) as writer,
        tqdm(total=total, unit="frame", desc="converting CALVIN") as progress,
    ):
        for segment, segment_windows in zip(segments, windows[: len(segments)], strict=True):
            for frame_id in range(segment.start, segment.end + 1):
                writer.add_frame(read_frame(frame_path(split_dir, frame_id), segment.scene, depth))
                progress.update()
            progress.set_postfix_str(f"encoding episode {writer.num_episodes}")
            writer.save_episode(windows=segment_windows)
            summary.frames_per_scene[segment.scene] += segment.num_frames
    summary.episodes = writer.num_episodes
    summary.frames = writer.num_frames
    summary.windows = writer.num_windows
    summary.labelled_frames = writer.num_labelled_frames
    summary.seconds = time.perf_counter() - began
    return summary
