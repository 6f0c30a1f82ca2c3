"""The gym_calvin play-dataset schema and the one writer that produces it.

Play data is a LeRobotDataset v3 with sparse language: every frame carries a `task` string (empty
where no labelled window covers it) and the labelled windows themselves live in a side file,
`meta/language_annotations.parquet`, for goal samplers that need the window bounds. The converter
from the real CALVIN dataset (`calvin-convert`) and the scripted play agent both write
through `PlayDatasetWriter`, so they produce identical features, names and side files.

This module needs LeRobot, pandas and SciPy only (no simulator). It imports LeRobot, `datasets`, pandas
and PyAV where a dataset is written or read, so that the schema alone (and so the data command lines'
`--help`) loads without torch.
"""

from __future__ import annotations

import contextlib
import shutil
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from gym_calvin.data.staging import check_root_is_free, commit, make_staging_dir, sigterm_as_exit
from gym_calvin.sim.action_modes import ACTION_MODES, get_action_mode
from gym_calvin.sim.state import BLOCK_COLORS

if TYPE_CHECKING:
    import pandas as pd
    from lerobot.configs import RGBEncoderConfig
    from lerobot.datasets import LeRobotDataset

FPS = 30  # CALVIN records play data and controls the robot at 30 Hz (calvin_env control_freq)
ROBOT_TYPE = "franka_panda"

STATIC_IMAGE = "observation.images.static"
GRIPPER_IMAGE = "observation.images.gripper"
STATE = "observation.state"
ENVIRONMENT_STATE = "observation.environment_state"
ACTION = "action"
ABSOLUTE_ACTION = "absolute_action"
# Depth sits outside "observation." on purpose: LeRobot applies a policy's observation delta
# indices to every observation.* key, and no policy here consumes depth.
STATIC_DEPTH = "depth_static"
GRIPPER_DEPTH = "depth_gripper"

STATIC_IMAGE_SHAPE = (200, 200, 3)  # CALVIN rgb_static
GRIPPER_IMAGE_SHAPE = (84, 84, 3)  # CALVIN rgb_gripper
STATIC_DEPTH_SHAPE = STATIC_IMAGE_SHAPE[:2]  # CALVIN depth_static
GRIPPER_DEPTH_SHAPE = GRIPPER_IMAGE_SHAPE[:2]  # CALVIN depth_gripper

_EULER = ("euler_x", "euler_y", "euler_z")
# CALVIN robot_obs (15): tool xyz, tool Euler xyz, gripper opening, 7 arm joints, last gripper command.
STATE_NAMES = (
    ("tcp_x", "tcp_y", "tcp_z")
    + tuple(f"tcp_{axis}" for axis in _EULER)
    + ("gripper_width",)
    + tuple(f"joint_{i}" for i in range(7))
    + ("gripper_action",)
)
# CALVIN scene_obs (24): four joints, two lights, then a pose per block. The block order is
# normalised to BLOCK_COLORS (red, blue, pink) whatever the scene stored.
ENVIRONMENT_STATE_NAMES = ("slider", "drawer", "button", "switch", "lightbulb", "led") + tuple(
    f"{color}_{axis}" for color in BLOCK_COLORS for axis in ("x", "y", "z", *_EULER)
)

LANGUAGE_ANNOTATIONS_PATH = Path("meta") / "language_annotations.parquet"
LANGUAGE_ANNOTATION_COLUMNS = (
    "window_index",
    "episode_index",
    "start_index",
    "end_index",
    "task_name",
    "sentence",
)
_ANNOTATION_DTYPES = {
    "window_index": "int64",
    "episode_index": "int64",
    "start_index": "int64",
    "end_index": "int64",
    "task_name": "string",
    "sentence": "string",
}


def video_encoder() -> RGBEncoderConfig:
    """The encoder settings of every camera stream.

    H.264 decodes several times faster on CPU than LeRobot's default AV1. A keyframe every second
    frame keeps random access cheap, `tune=fastdecode` (no CABAC) speeds decoding further and
    CRF 18 keeps the small CALVIN images close to lossless.
    """
    from lerobot.configs import RGBEncoderConfig

    return RGBEncoderConfig(vcodec="h264", pix_fmt="yuv420p", g=2, crf=18, preset="fast", fast_decode=1)


def _state_columns(joined_state: bool) -> tuple[tuple[str, tuple[str, ...]], ...]:
    """(key, names) of the state columns: robot and scene apart, or with `joined_state` the scene's
    values appended to `observation.state` (39) for policies that read only that key (LeRobot's
    multi_task_dit, smolvla, pi0)."""
    if joined_state:
        return ((STATE, STATE_NAMES + ENVIRONMENT_STATE_NAMES),)
    return ((STATE, STATE_NAMES), (ENVIRONMENT_STATE, ENVIRONMENT_STATE_NAMES))


def play_features(
    cameras: bool = True, depth: bool = False, action_mode: str = "relative", joined_state: bool = False
) -> dict[str, dict]:
    """The LeRobot feature spec of a play dataset (cameras omitted for state-only data) whose
    `action` column is in the env's `action_mode` (state columns: `_state_columns`)."""
    mode = get_action_mode(action_mode)
    features: dict[str, dict] = {}
    if cameras:
        for key, shape in ((STATIC_IMAGE, STATIC_IMAGE_SHAPE), (GRIPPER_IMAGE, GRIPPER_IMAGE_SHAPE)):
            features[key] = {"dtype": "video", "shape": shape, "names": ["height", "width", "channels"]}
    for key, names in (
        *_state_columns(joined_state),
        (ACTION, mode.names),
        (ABSOLUTE_ACTION, ACTION_MODES["absolute"].names),
    ):
        features[key] = {"dtype": "float32", "shape": (len(names),), "names": list(names)}
    if depth:
        for key, shape in ((STATIC_DEPTH, STATIC_DEPTH_SHAPE), (GRIPPER_DEPTH, GRIPPER_DEPTH_SHAPE)):
            features[key] = {"dtype": "float32", "shape": shape, "names": ["height", "width"]}
    return features


@dataclass(frozen=True)
class LanguageWindow:
    """A labelled stretch of one episode; `start` and `end` are frame indices in it, end inclusive."""

    start: int
    end: int
    task_name: str
    sentence: str


@contextlib.contextmanager
def quiet_episode_saving():
    """Silence the `datasets` library's per-episode "Map" bars and libav's per-video encoder
    statistics (a dozen `[libx264 @ ...]` lines per video), which would interleave with our bar."""
    import av
    import datasets

    enabled = datasets.is_progress_bar_enabled()
    datasets.disable_progress_bars()
    av.logging.set_libav_level(av.logging.ERROR)
    try:
        yield
    finally:
        av.logging.set_libav_level(av.logging.INFO)  # libav's default
        if enabled:
            datasets.enable_progress_bars()


def frame_tasks(num_frames: int, windows: Sequence[LanguageWindow]) -> list[str]:
    """The per-frame `task` of an episode: the sentence of the task being done at that frame.

    CALVIN's windows overlap. A frame takes the sentence of the covering window that ends first at
    or after it (the next task to be completed); among windows with that end, the one that starts
    last (the tightest); then the earliest given. Frames outside every window get "".
    """
    tasks = [""] * num_frames
    ranked = sorted(range(len(windows)), key=lambda i: (windows[i].end, -windows[i].start, i))
    for i in reversed(ranked):  # the best-ranked window paints last and wins
        window = windows[i]
        tasks[window.start : window.end + 1] = [window.sentence] * (window.end - window.start + 1)
    return tasks


def read_language_annotations(root: str | Path) -> pd.DataFrame:
    """All labelled windows of a play dataset, indices global (matching the dataset's `index`)."""
    import pandas as pd

    path = Path(root) / LANGUAGE_ANNOTATIONS_PATH
    if not path.is_file():
        raise FileNotFoundError(f"{path} not found: {root} is not a gym_calvin play dataset")
    annotations = pd.read_parquet(path)
    missing = [column for column in LANGUAGE_ANNOTATION_COLUMNS if column not in annotations.columns]
    if missing:
        raise ValueError(f"{path} lacks the columns {missing}")
    return annotations


class PlayDatasetWriter:
    """Writes a play dataset to `root`, all or nothing.

    Use as a context manager. Frames go to a temporary sibling of `root`; on a clean exit the
    dataset is finalised, the side file written and the whole directory renamed into place. On any
    exception, and on SIGTERM (which Python's default handler would turn into an exit without any
    clean-up), the temporary directory is removed and `root` is left as it was. An existing
    non-empty `root` is refused unless `overwrite=True` and it is a LeRobot dataset; it is then
    replaced only once the new dataset is complete.

        with PlayDatasetWriter(root, "user/calvin_play") as writer:
            for frame in episode:
                writer.add_frame(frame)  # {feature key: array}, see play_features()
            writer.save_episode(windows=[LanguageWindow(3, 66, "open_drawer", "open the drawer")])
    """

    def __init__(
        self,
        root: str | Path,
        repo_id: str,
        *,
        cameras: bool = True,
        depth: bool = False,
        action_mode: str = "relative",
        joined_state: bool = False,
        overwrite: bool = False,
    ):
        self.root = Path(root).absolute()
        self.repo_id = repo_id
        self.features = play_features(cameras=cameras, depth=depth, action_mode=action_mode, joined_state=joined_state)
        self.action_mode = action_mode
        self.joined_state = joined_state
        self.overwrite = overwrite
        self.num_episodes = 0
        self.num_frames = 0
        self.num_labelled_frames = 0
        self._windows: list[dict] = []
        self._episode_frames = 0
        self._staging_dir: Path | None = None
        self._dataset: LeRobotDataset | None = None
        self._sigterm: contextlib.AbstractContextManager | None = None

    @property
    def num_windows(self) -> int:
        return len(self._windows)

    def __enter__(self) -> PlayDatasetWriter:
        from lerobot.datasets import LeRobotDataset

        check_root_is_free(self.root, self.overwrite)
        self._sigterm = sigterm_as_exit()
        self._sigterm.__enter__()
        self._staging_dir = make_staging_dir(self.root)
        try:
            self._dataset = LeRobotDataset.create(
                repo_id=self.repo_id,
                fps=FPS,
                features=self.features,
                root=self._staging_dir / self.root.name,
                robot_type=ROBOT_TYPE,
                use_videos=True,
                rgb_encoder=video_encoder(),
            )
        except BaseException:
            shutil.rmtree(self._staging_dir, ignore_errors=True)
            self._restore_sigterm()
            raise
        return self

    def _restore_sigterm(self) -> None:
        if self._sigterm is not None:
            self._sigterm.__exit__(None, None, None)
            self._sigterm = None

    def __exit__(self, exc_type, exc, traceback) -> None:
        try:
            if exc_type is None:
                self._finish()
        finally:
            if self._dataset is not None:
                with contextlib.suppress(Exception):
                    self._dataset.finalize()  # releases LeRobot's file handles on the error path
            shutil.rmtree(self._staging_dir, ignore_errors=True)
            self._dataset = None
            self._restore_sigterm()

    def add_frame(self, frame: Mapping[str, np.ndarray]) -> None:
        """Append one frame (a value for every key of `play_features()`, `action` as CALVIN's
        rel_actions) to the current episode; other action modes store `absolute_action` in their
        form as `action`, and a joined-state writer appends the scene's state to the robot's."""
        dataset = self._require_open()
        if self.joined_state and ENVIRONMENT_STATE in frame:
            frame = dict(frame)
            scene_state = frame.pop(ENVIRONMENT_STATE)
            if STATE in frame:
                frame[STATE] = np.concatenate([np.asarray(frame[STATE]), np.asarray(scene_state)])
        validated = self._validate_frame(frame)
        if self.action_mode != "relative":
            validated[ACTION] = get_action_mode(self.action_mode).from_absolute(validated[ABSOLUTE_ACTION])
        # The task is only known once the episode's windows are; save_episode() fills it in.
        dataset.add_frame({**validated, "task": ""})
        self._episode_frames += 1

    def save_episode(self, windows: Sequence[LanguageWindow] = ()) -> None:
        """Close the current episode; `windows` are its labelled windows in episode frame indices."""
        dataset = self._require_open()
        if self._episode_frames == 0:
            raise ValueError("save_episode() called with no frame added since the last episode")
        num_frames = self._episode_frames
        for window in windows:
            self._validate_window(window, num_frames)
        tasks = frame_tasks(num_frames, windows)
        # LeRobot takes the task per frame at add_frame(); replacing the buffered placeholders
        # lets a task be labelled after it was performed, without holding frames in memory.
        dataset.writer.episode_buffer["task"] = tasks
        # LeRobot numbers an episode's new tasks in the iteration order of a set of strings, which
        # changes with Python's hash seed; registering them first, in the order they appear, keeps
        # task_index the same for the same data.
        dataset.meta.save_episode_tasks(list(dict.fromkeys(tasks)))
        first_index = self.num_frames
        # Sequential encoding: LeRobot's parallel path forks a process pool from this (threaded)
        # process per episode, which risks deadlocks in long conversions for little gain here.
        with quiet_episode_saving():
            dataset.save_episode(parallel_encoding=False)
        for window in sorted(windows, key=lambda w: (w.start, w.end)):
            self._windows.append(
                {
                    "window_index": len(self._windows),
                    "episode_index": self.num_episodes,
                    "start_index": first_index + window.start,
                    "end_index": first_index + window.end,
                    "task_name": window.task_name,
                    "sentence": window.sentence,
                }
            )
        self.num_episodes += 1
        self.num_frames += num_frames
        self.num_labelled_frames += sum(1 for task in tasks if task)
        self._episode_frames = 0

    def _require_open(self) -> LeRobotDataset:
        if self._dataset is None:
            raise RuntimeError("PlayDatasetWriter is used outside its `with` block")
        return self._dataset

    def _validate_frame(self, frame: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        missing = sorted(set(self.features) - set(frame))
        unexpected = sorted(set(frame) - set(self.features))
        if missing or unexpected:
            raise ValueError(f"frame has missing keys {missing} and unexpected keys {unexpected}")
        validated = {}
        for key, feature in self.features.items():
            value = frame[key]
            if not isinstance(value, np.ndarray):
                raise TypeError(f"frame['{key}'] is a {type(value).__name__}, expected a numpy array")
            if value.shape != tuple(feature["shape"]):
                raise ValueError(f"frame['{key}'] has shape {value.shape}, expected {tuple(feature['shape'])}")
            if feature["dtype"] == "video":
                if value.dtype != np.uint8:
                    raise ValueError(f"frame['{key}'] has dtype {value.dtype}, expected uint8")
                validated[key] = value
            else:
                if not np.issubdtype(value.dtype, np.floating):
                    raise ValueError(f"frame['{key}'] has dtype {value.dtype}, expected floating point")
                if not np.all(np.isfinite(value)):
                    raise ValueError(f"frame['{key}'] holds non-finite values")
                validated[key] = value.astype(np.float32)
        return validated

    @staticmethod
    def _validate_window(window: LanguageWindow, num_frames: int) -> None:
        if not 0 <= window.start <= window.end < num_frames:
            raise ValueError(f"{window} does not lie within the episode's {num_frames} frames")
        if not window.task_name or not window.sentence:
            raise ValueError(f"{window} needs a task name and a sentence")

    def _finish(self) -> None:
        if self._episode_frames:
            raise RuntimeError(f"{self._episode_frames} frames were added after the last save_episode()")
        if self.num_episodes == 0:
            raise ValueError(f"no episode was saved; nothing written to {self.root}")
        import pandas as pd

        self._dataset.finalize()
        staged = Path(self._dataset.root)
        columns = {column: [window[column] for window in self._windows] for column in LANGUAGE_ANNOTATION_COLUMNS}
        annotations = pd.DataFrame(columns).astype(_ANNOTATION_DTYPES)
        annotations.to_parquet(staged / LANGUAGE_ANNOTATIONS_PATH, index=False)
        commit(staged, self.root, self._staging_dir, self.overwrite)
