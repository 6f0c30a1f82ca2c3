"""CALVIN's files in the layouts of the community's CALVIN LeRobotDatasets on the Hugging Face hub.

Each of those datasets holds only CALVIN's language windows, one LeRobot episode per window (the
windows overlap, so a frame can be in several episodes), its `task` the window's sentence, and
no unlabelled play. They differ in format, keys, dtypes, fps and actions (docs/calvin.md,
"CALVIN datasets on the hub"):

- `fywang` (fywang/calvin-task-*-lerobot): LeRobot v2.1, images in the parquet files, the camera
  shapes written channels first under the names height, width, channels; float64 states;
  `action` = rel_actions; fps labelled 10 over CALVIN's 30 Hz frames; a window's last frame dropped;
  the training windows, then the validation ones (pass both splits, in that order).
- `traly` (Traly/calvin_abc_d-lerobot): LeRobot v3.0, H.264 videos, float32 named axes, `action` =
  CALVIN's absolute `actions`, `action.relative` = rel_actions, fps 30, windows whole.
- `openpi`: openpi's keys `image`, `wrist_image`, `state` (robot_obs: the sets do not say), `rel_actions`;
  fps labelled 10; written as v2.1 (the published sets are v2.0).
- `collision_code`: the 8-value state `[robot_obs[:6], 0, robot_obs[6]]` and `actions` = rel_actions.
- `sixpigs1`: cameras `observation.images.rgb_static` / `rgb_gripper`, `action` = absolute actions.

The v2.1 layouts are written as LeRobot v2.1 wrote them (per-episode parquet files, jsonl metadata),
so LeRobot's own `convert_dataset_v21_to_v30` is the first step to use them, as for the downloads.
Scene states keep CALVIN's own block order, as the hub's datasets do. Users can make these datasets
from a CALVIN split; the tests make small ones from splits they write in our env.

    python -m gym_calvin.data.hub_layouts --layout traly --input task_ABC_D/training \
        --output-root /data/lerobot/calvin_abc_traly --repo-id you/calvin_abc_traly
"""

from __future__ import annotations

import argparse
import io
import json
import subprocess
import sys
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from PIL import Image
from tqdm import tqdm

from gym_calvin.data.convert import LANG_ANNOTATIONS, CalvinWindow, check_frames_exist, frame_path, load_windows
from gym_calvin.data.dataset import (
    ENVIRONMENT_STATE,
    GRIPPER_IMAGE_SHAPE,
    ROBOT_TYPE,
    STATE,
    STATE_NAMES,
    STATIC_IMAGE_SHAPE,
    quiet_episode_saving,
    video_encoder,
)
from gym_calvin.data.staging import staged_dataset
from gym_calvin.sim.action_modes import ACTION_MODES
from gym_calvin.state_layouts import collision_code_state

if TYPE_CHECKING:
    import datasets

V21, V30 = "v2.1", "v3.0"
TOP, WRIST = "observation.images.top", "observation.images.wrist"
CAMERAS = (("rgb_static", STATIC_IMAGE_SHAPE), ("rgb_gripper", GRIPPER_IMAGE_SHAPE))  # CALVIN's npz keys, shapes
V21_CHUNK_SIZE = 1000  # episodes per data chunk folder in LeRobot v2.1
V21_DATA_PATH = "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet"
SCENE_OBS_NAMES = ("slider", "drawer", "button", "switch", "lightbulb", "led") + tuple(
    f"block_{i}_{axis}" for i in range(3) for axis in ("x", "y", "z", "euler_x", "euler_y", "euler_z")
)


@dataclass(frozen=True)
class HubLayout:
    """How one family of hub datasets stores a CALVIN frame."""

    version: str
    fps: int
    cameras: tuple[str, str]  # keys of rgb_static and rgb_gripper
    state_key: str
    actions: tuple[tuple[str, str], ...]  # (key, CALVIN npz key) of each action column
    state: Callable[[np.ndarray], np.ndarray] | None = None  # from robot_obs; None: robot_obs itself
    environment_state_key: str | None = None
    float_dtype: str = "float32"
    window_end_inclusive: bool = True
    channels_first_shapes: bool = False  # shapes (3, h, w) under the names (height, width, channels)
    named_axes: bool = False


HUB_LAYOUTS = {
    "fywang": HubLayout(
        V21, 10, (TOP, WRIST), STATE, (("action", "rel_actions"),), environment_state_key=ENVIRONMENT_STATE,
        float_dtype="float64", window_end_inclusive=False, channels_first_shapes=True,
    ),
    "traly": HubLayout(
        V30, 30, (TOP, WRIST), STATE, (("action", "actions"), ("action.relative", "rel_actions")),
        environment_state_key=ENVIRONMENT_STATE, named_axes=True,
    ),
    "openpi": HubLayout(V21, 10, ("image", "wrist_image"), "state", (("rel_actions", "rel_actions"),)),
    "collision_code": HubLayout(V21, 30, (TOP, WRIST), STATE, (("actions", "rel_actions"),), collision_code_state),
    "sixpigs1": HubLayout(
        V21, 30, ("observation.images.rgb_static", "observation.images.rgb_gripper"), STATE, (("action", "actions"),)
    ),
}  # fmt: skip


def _vector(name_key: str, names: Sequence[str], dtype: str, named: bool) -> dict:
    return {"dtype": dtype, "shape": (len(names),), "names": {name_key: list(names)} if named else None}


def layout_features(layout: HubLayout) -> dict[str, dict]:
    """The published features of `layout` (LeRobot's frame-index columns aside)."""
    dtype = "image" if layout.version == V21 else "video"
    features = {}
    for key, (_, shape) in zip(layout.cameras, CAMERAS, strict=True):
        shape = (shape[2], shape[0], shape[1]) if layout.channels_first_shapes else shape
        features[key] = {"dtype": dtype, "shape": shape, "names": ["height", "width", "channels"]}
    state_names = STATE_NAMES if layout.state is None else [f"state_{i}" for i in range(8)]
    features[layout.state_key] = _vector("axes", state_names, layout.float_dtype, layout.named_axes)
    if layout.environment_state_key:
        features[layout.environment_state_key] = _vector("axes", SCENE_OBS_NAMES, layout.float_dtype, layout.named_axes)
    for key, source in layout.actions:
        names = ACTION_MODES["relative" if source == "rel_actions" else "absolute"].names
        features[key] = _vector("axes", names, layout.float_dtype, layout.named_axes)
    return features


@dataclass(frozen=True)
class Episode:
    """One published episode: a language window's frames (CALVIN ids) in one split."""

    split_dir: Path
    frame_ids: range
    sentence: str


def layout_episodes(split_dirs: Sequence[Path], layout: HubLayout) -> list[Episode]:
    """One episode per language window of each split, the splits in the order given (a window left
    without frames by an exclusive end gives none)."""
    episodes = []
    for split_dir in split_dirs:
        windows: list[CalvinWindow] = load_windows(split_dir)
        for window in windows:
            end = window.end + 1 if layout.window_end_inclusive else window.end
            if end > window.start:  # a one-frame window without its last frame is empty
                episodes.append(Episode(split_dir, range(window.start, end), window.sentence))
    return episodes


def _frames(episode: Episode, layout: HubLayout, features: dict) -> Iterator[dict[str, np.ndarray]]:
    for frame_id in episode.frame_ids:
        with np.load(frame_path(episode.split_dir, frame_id)) as npz:
            frame = {key: npz[source] for key, (source, _) in zip(layout.cameras, CAMERAS, strict=True)}
            robot_obs = npz["robot_obs"]
            frame[layout.state_key] = robot_obs if layout.state is None else layout.state(robot_obs)
            if layout.environment_state_key:
                frame[layout.environment_state_key] = npz["scene_obs"]
            frame.update({key: npz[source] for key, source in layout.actions})
        yield {
            key: value if features[key]["dtype"] in ("image", "video") else value.astype(features[key]["dtype"])
            for key, value in frame.items()
        }


def _png(image: np.ndarray) -> dict:
    buffer = io.BytesIO()
    Image.fromarray(image).save(buffer, format="PNG")
    return {"bytes": buffer.getvalue(), "path": None}


def _stats(values: np.ndarray, is_image: bool) -> dict[str, list]:
    """LeRobot's per-episode stats: per channel over the frames, in [0, 1], for images."""
    values = values.astype(np.float64)
    axes = (0, 1, 2) if is_image else 0
    if is_image:
        values = values / 255.0
    stats = {name: fn(values, axis=axes) for name, fn in (("min", np.min), ("max", np.max), ("mean", np.mean))}
    stats["std"] = np.std(values, axis=axes)
    if is_image:  # (3,) -> LeRobot's (3, 1, 1)
        stats = {name: value[:, None, None] for name, value in stats.items()}
    return {**{name: value.tolist() for name, value in stats.items()}, "count": [len(values)]}


def _write_jsonl(path: Path, rows: Sequence[dict]) -> None:
    path.write_text("".join(json.dumps(row) + "\n" for row in rows))


def _index_features() -> dict[str, dict]:
    one = {"shape": (1,), "names": None}
    return {
        "timestamp": {"dtype": "float32", **one},
        **{key: {"dtype": "int64", **one} for key in ("frame_index", "episode_index", "index", "task_index")},
    }


def _hf_features(features: dict[str, dict]) -> datasets.Features:
    import datasets

    hf = {}
    for key, feature in features.items():
        if feature["dtype"] == "image":
            hf[key] = datasets.Image()
        elif feature["shape"] == (1,):
            hf[key] = datasets.Value(feature["dtype"])
        else:
            hf[key] = datasets.Sequence(datasets.Value(feature["dtype"]), length=feature["shape"][0])
    return datasets.Features(hf)


def write_v21(root: Path, repo_id: str, layout: HubLayout, episodes: Sequence[Episode]) -> None:
    """`episodes` as a LeRobot v2.1 dataset with its images in the parquet files."""
    import datasets

    features = {**layout_features(layout), **_index_features()}
    tasks = list(dict.fromkeys(episode.sentence for episode in episodes))
    task_index = {task: i for i, task in enumerate(tasks)}
    episode_rows, stats_rows, total = [], [], 0
    for episode_index, episode in enumerate(tqdm(episodes, desc=f"{repo_id} episodes", unit="episode")):
        frames = list(_frames(episode, layout, features))
        n = len(frames)
        columns = {key: [frame[key] for frame in frames] for key in frames[0]}
        columns |= {
            "timestamp": list(np.arange(n, dtype=np.float32) / layout.fps),
            "frame_index": list(range(n)),
            "episode_index": [episode_index] * n,
            "index": list(range(total, total + n)),
            "task_index": [task_index[episode.sentence]] * n,
        }
        stats = {
            key: _stats(np.stack([np.asarray(value) for value in values]), features[key]["dtype"] == "image")
            for key, values in columns.items()
        }
        for key in layout.cameras:
            columns[key] = [_png(image) for image in columns[key]]
        path = root / V21_DATA_PATH.format(episode_chunk=episode_index // V21_CHUNK_SIZE, episode_index=episode_index)
        path.parent.mkdir(parents=True, exist_ok=True)
        with quiet_episode_saving():
            datasets.Dataset.from_dict(columns, features=_hf_features(features)).to_parquet(path)
        episode_rows.append({"episode_index": episode_index, "tasks": [episode.sentence], "length": n})
        stats_rows.append({"episode_index": episode_index, "stats": stats})
        total += n
    info = {
        "codebase_version": V21,
        "robot_type": ROBOT_TYPE,
        "total_episodes": len(episodes),
        "total_frames": total,
        "total_tasks": len(tasks),
        "total_videos": 0,
        "total_chunks": (len(episodes) - 1) // V21_CHUNK_SIZE + 1,
        "chunks_size": V21_CHUNK_SIZE,
        "fps": layout.fps,
        "splits": {"train": f"0:{len(episodes)}"},
        "data_path": V21_DATA_PATH,
        "video_path": None,
        "features": features,
    }
    meta = root / "meta"
    meta.mkdir(parents=True, exist_ok=True)
    (meta / "info.json").write_text(json.dumps(info, indent=4))
    _write_jsonl(meta / "episodes.jsonl", episode_rows)
    _write_jsonl(meta / "episodes_stats.jsonl", stats_rows)
    _write_jsonl(meta / "tasks.jsonl", [{"task_index": i, "task": task} for i, task in enumerate(tasks)])


def write_v30(root: Path, repo_id: str, layout: HubLayout, episodes: Sequence[Episode]) -> None:
    """`episodes` as a LeRobot v3.0 dataset with H.264 videos, written by LeRobot itself."""
    from lerobot.datasets import LeRobotDataset

    features = layout_features(layout)
    dataset = LeRobotDataset.create(
        repo_id=repo_id,
        fps=layout.fps,
        features=features,
        root=root,
        robot_type=ROBOT_TYPE,
        use_videos=True,
        rgb_encoder=video_encoder(),
    )
    try:
        for episode in tqdm(episodes, desc=f"{repo_id} episodes", unit="episode"):
            for frame in _frames(episode, layout, features):
                dataset.add_frame({**frame, "task": episode.sentence})
            with quiet_episode_saving():
                dataset.save_episode(parallel_encoding=False)
    finally:
        dataset.finalize()


def write_layout(
    split_dirs: Sequence[str | Path], output_root: str | Path, repo_id: str, layout: str, overwrite: bool = False
) -> int:
    """Writes the CALVIN splits `split_dirs` as a dataset in `layout` at `output_root`, all or
    nothing; returns the number of episodes (language windows)."""
    if layout not in HUB_LAYOUTS:
        raise ValueError(f"Unknown layout {layout!r}; valid layouts: {', '.join(HUB_LAYOUTS)}")
    spec = HUB_LAYOUTS[layout]
    episodes = layout_episodes([Path(split_dir) for split_dir in split_dirs], spec)
    if not episodes:
        raise ValueError(f"{', '.join(map(str, split_dirs))}: no language window to write")
    for split_dir in dict.fromkeys(episode.split_dir for episode in episodes):
        window_ids = (f for episode in episodes if episode.split_dir == split_dir for f in episode.frame_ids)
        check_frames_exist(split_dir, window_ids, split_dir / LANG_ANNOTATIONS)
    with staged_dataset(Path(output_root).absolute(), overwrite) as staged:
        (write_v21 if spec.version == V21 else write_v30)(staged, repo_id, spec, episodes)
    return len(episodes)


def convert_to_v30(root: str | Path, repo_id: str) -> None:
    """LeRobot's own `convert_dataset_v21_to_v30` on the v2.1 dataset at `root`, run as a user runs it
    on a download (in place; LeRobot keeps the v2.1 files beside it as `<root>_old`)."""
    command = [sys.executable, "-m", "lerobot.scripts.convert_dataset_v21_to_v30", f"--repo-id={repo_id}"]
    out = subprocess.run([*command, f"--root={root}", "--push-to-hub=false"], capture_output=True, text=True)
    if out.returncode != 0:
        raise RuntimeError(f"LeRobot's v2.1 -> v3.0 conversion of {root} failed:\n{out.stderr[-3000:]}")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--layout", choices=sorted(HUB_LAYOUTS), required=True)
    parser.add_argument(
        "--input", type=Path, action="append", required=True, help="a CALVIN split; repeat for training, validation"
    )
    parser.add_argument("--output-root", type=Path, required=True, help="directory of the new dataset")
    parser.add_argument("--repo-id", required=True, help="dataset name, e.g. you/calvin_abc_traly")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing dataset at --output-root")
    args = parser.parse_args(argv)
    try:
        count = write_layout(args.input, args.output_root, args.repo_id, args.layout, args.overwrite)
    except (FileNotFoundError, FileExistsError, ValueError) as exc:
        sys.exit(f"error: {exc}")
    print(f"{args.output_root}: {count} episodes in the {args.layout} layout")


if __name__ == "__main__":
    main()
