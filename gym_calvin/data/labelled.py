"""The labelled part of a play dataset as a dataset of its own, for policies that learn from language only.

LeRobot's language-conditioned policies (multi_task_dit, smolvla, pi0) train on every frame they
are given, with the frame's `task` as its instruction. On play data most frames carry no
instruction (task ""), and an action chunk that runs past the end of a labelled stretch would
teach the instruction what the robot did after it. The export keeps only the labelled frames and
makes every stretch of consecutive frames with one instruction an episode of its own, so chunks end
with the instruction's stretch (a policy that pads chunks past an episode's end should mask the padded
actions out of its loss). Each such episode is one language window (its whole length) of the new
dataset, which keeps the play-data schema. `joined_state` appends the scene's state to
`observation.state` for policies that read no `observation.environment_state`
(`gym_calvin.data.dataset.play_features`); the env's `--env.joined_state=true` matches it, and MDT's
state presets, which read the scene apart, do not train on such a dataset.

    .venv/bin/python -m gym_calvin.data.labelled outputs/main/play_D_... outputs/labelled --joined-state
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from gym_calvin.data.dataset import (
    ACTION,
    ENVIRONMENT_STATE,
    GRIPPER_DEPTH,
    STATIC_DEPTH,
    LanguageWindow,
    PlayDatasetWriter,
    play_features,
    read_language_annotations,
)
from gym_calvin.sim.action_modes import ACTION_MODES


@dataclass(frozen=True)
class Stretch:
    """Frames `start`..`end` (inclusive, rows of the source dataset) of one episode, all with `sentence`."""

    episode_index: int
    start: int
    end: int
    sentence: str


def labelled_stretches(episode_index: np.ndarray, tasks: Sequence[str]) -> list[Stretch]:
    """The maximal runs of consecutive frames of one episode with one non-empty task."""
    stretches = []
    start = 0
    for i in range(1, len(tasks) + 1):
        if i < len(tasks) and tasks[i] == tasks[start] and episode_index[i] == episode_index[start]:
            continue
        if tasks[start]:
            stretches.append(Stretch(int(episode_index[start]), start, i - 1, tasks[start]))
        start = i
    return stretches


def _action_mode(features: dict) -> str:
    names = list(features[ACTION]["names"])
    for name, mode in ACTION_MODES.items():
        if names == list(mode.names):
            return name
    raise ValueError(f"the dataset's action names {names} match none of the env's action modes")


def _task_name(annotations, index: int, sentence: str) -> str:
    """The task name of the language window that gave the frame of dataset `index` its sentence."""
    covering = annotations[
        (annotations.start_index <= index) & (annotations.end_index >= index) & (annotations.sentence == sentence)
    ]
    if covering.empty:
        raise ValueError(f"frame {index} has the task {sentence!r} but no language window gives it")
    return str(covering.task_name.iloc[0])


def export_labelled(
    play_root: str | Path, out_root: str | Path, repo_id: str, *, joined_state: bool = False, overwrite: bool = False
) -> int:
    """Write the labelled stretches of the play dataset at `play_root` to `out_root` (all or nothing,
    through `PlayDatasetWriter`); returns the number of frames written."""
    from lerobot.datasets import LeRobotDataset  # here, so that `--help` loads without torch

    play_root = Path(play_root)
    annotations = read_language_annotations(play_root)
    source = LeRobotDataset(f"local/{play_root.name}", root=play_root, return_uint8=True)
    features = source.meta.features
    if ENVIRONMENT_STATE not in features:
        raise ValueError(f"{play_root} has no {ENVIRONMENT_STATE}: export from a play dataset with the scene apart")
    cameras = bool(source.meta.camera_keys)
    depth = STATIC_DEPTH in features and GRIPPER_DEPTH in features
    action_mode = _action_mode(features)
    wanted = play_features(cameras=cameras, depth=depth, action_mode=action_mode)
    # Vectors are read at once; depth maps (~160 kB a frame) and video frames one frame at a time.
    vectors = [key for key, spec in wanted.items() if spec["dtype"] != "video" and len(spec["shape"]) == 1]
    maps = [key for key, spec in wanted.items() if spec["dtype"] != "video" and len(spec["shape"]) > 1]
    columns = source.hf_dataset.select_columns([*vectors, "index", "episode_index", "task_index"])
    columns = columns.with_format("numpy")[:]
    frames_of_maps = source.hf_dataset.select_columns(maps).with_format("numpy") if maps else None
    task_of_index = list(source.meta.tasks.index)
    tasks = [task_of_index[int(i)] for i in columns["task_index"]]
    stretches = labelled_stretches(np.asarray(columns["episode_index"]), tasks)
    if not stretches:
        raise ValueError(f"{play_root} has no labelled frames (every task is empty)")
    written = 0
    with PlayDatasetWriter(
        out_root,
        repo_id,
        cameras=cameras,
        depth=depth,
        action_mode=action_mode,
        joined_state=joined_state,
        overwrite=overwrite,
    ) as writer:
        for stretch in tqdm(stretches, desc="labelled stretches", unit="episode"):
            for row in range(stretch.start, stretch.end + 1):
                frame = {key: np.asarray(columns[key][row]) for key in vectors}
                if frames_of_maps is not None:
                    frame.update({key: np.asarray(value) for key, value in frames_of_maps[row].items()})
                if cameras:
                    item = source[row]
                    for key in source.meta.camera_keys:  # decoded as uint8 CHW
                        frame[key] = item[key].permute(1, 2, 0).numpy()
                writer.add_frame(frame)
            length = stretch.end - stretch.start + 1
            task_name = _task_name(annotations, int(columns["index"][stretch.start]), stretch.sentence)
            window = LanguageWindow(0, length - 1, task_name, stretch.sentence)
            writer.save_episode(windows=[window])
            written += length
    return written


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("play_root", type=Path, help="a gym_calvin play dataset")
    parser.add_argument("out_root", type=Path, help="where the labelled dataset goes")
    parser.add_argument("--repo-id", help="the new dataset's repo id (default: local/<out_root's name>)")
    parser.add_argument("--joined-state", action="store_true", help=f"fold {ENVIRONMENT_STATE} into the state")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing LeRobot dataset at out_root")
    args = parser.parse_args(argv)
    repo_id = args.repo_id or f"local/{args.out_root.name}"
    frames = export_labelled(
        args.play_root, args.out_root, repo_id, joined_state=args.joined_state, overwrite=args.overwrite
    )
    print(f"{frames} labelled frames of {args.play_root} written to {args.out_root}")


if __name__ == "__main__":
    main()
