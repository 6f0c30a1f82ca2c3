"""A tiny synthetic play dataset in the play-data schema, for tests and smoke runs.

Each episode pushes a point (the red block's xy in `observation.environment_state`) in one of
four directions with a constant action; which direction is visible only in the future (the goal
frame or state) or in the episode's language label. So the right action depends on the goal
alone: a policy that ignores its goal is at chance (25%).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .dataset import (
    ABSOLUTE_ACTION,
    ACTION,
    ENVIRONMENT_STATE,
    GRIPPER_IMAGE,
    GRIPPER_IMAGE_SHAPE,
    STATE,
    STATIC_IMAGE,
    STATIC_IMAGE_SHAPE,
    LanguageWindow,
    PlayDatasetWriter,
)

DIRECTIONS = {
    "push_point_right": ((1.0, 0.0), "push the point to the right"),
    "push_point_left": ((-1.0, 0.0), "push the point to the left"),
    "push_point_forward": ((0.0, 1.0), "push the point away from you"),
    "push_point_back": ((0.0, -1.0), "pull the point toward you"),
}
STEP = 0.01  # metres the point moves per frame
RED_XY = slice(6, 8)  # red block x, y in scene_obs (after slider, drawer, button, switch, lightbulb, led)


def render_point(xy: np.ndarray, shape: tuple[int, int, int]) -> np.ndarray:
    """A grey image with a red square where the point is (xy in [-0.5, 0.5]^2)."""
    h, w, _ = shape
    image = np.full(shape, 96, dtype=np.uint8)
    row = int(np.clip((0.5 - xy[1]) * h, 0, h - 1))
    col = int(np.clip((xy[0] + 0.5) * w, 0, w - 1))
    half = max(2, h // 20)
    image[max(0, row - half) : row + half, max(0, col - half) : col + half] = (220, 30, 30)
    return image


def write_synthetic_play_dataset(
    root: str | Path,
    repo_id: str = "local/synthetic_play",
    *,
    num_episodes: int = 8,
    frames_per_episode: int = 40,
    cameras: bool = True,
    labelled_window: int = 16,
    seed: int = 0,
) -> Path:
    """Write the dataset; every episode's last `labelled_window` frames carry its sentence."""
    rng = np.random.default_rng(seed)
    names = list(DIRECTIONS)
    with PlayDatasetWriter(root, repo_id, cameras=cameras) as writer:
        for episode in range(num_episodes):
            task = names[episode % len(names)]
            direction, sentence = DIRECTIONS[task]
            xy = rng.uniform(-0.15, 0.15, size=2)
            for _ in range(frames_per_episode):
                scene_obs = np.zeros(24, dtype=np.float32)
                scene_obs[RED_XY] = xy
                robot_obs = rng.normal(0.0, 0.01, size=15).astype(np.float32)
                action = np.array([*direction, 0, 0, 0, 0, 1], dtype=np.float32)
                frame = {
                    STATE: robot_obs,
                    ENVIRONMENT_STATE: scene_obs,
                    ACTION: action,
                    ABSOLUTE_ACTION: np.array([*xy, 0, 0, 0, 0, 1], dtype=np.float32),
                }
                if cameras:
                    frame[STATIC_IMAGE] = render_point(xy, STATIC_IMAGE_SHAPE)
                    frame[GRIPPER_IMAGE] = render_point(xy, GRIPPER_IMAGE_SHAPE)
                writer.add_frame(frame)
                xy = xy + STEP * np.asarray(direction)
            start = frames_per_episode - labelled_window
            writer.save_episode(windows=[LanguageWindow(start, frames_per_episode - 1, task, sentence)])
    return Path(root)
