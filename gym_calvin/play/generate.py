"""CALVIN-style play data made by the scripted play agent, as a gym_calvin play dataset.

A play episode starts from one of CALVIN's 192 symbolic initial states (random physical layout)
and chains random applicable tasks (CALVIN's symbolic state machine, read off the physical scene
after every task) back to back at 30 Hz. Each frame records robot_obs (observation.state),
scene_obs with the blocks as red, blue, pink (observation.environment_state), CALVIN's
rel_actions (action, exactly what the env executed) and the absolute tool-pose action
(absolute_action), plus the static and gripper images unless `cameras` is False. With another
`action_mode` of the env, `action` is the absolute tool pose in that mode's form
(`gym_calvin.data.dataset.action_in_mode`), the actions to train a policy for that mode on.

Sparse language as in CALVIN: a completed task can get a window ending at the first frame that
shows it done, labelled with a random training paraphrase; the window spans CALVIN's 64 frames, or
with `language_windows="attempt"` the agent's whole attempt and at least those 64 frames
(`play.agent.LANGUAGE_WINDOWS`). The generator keeps the windows written at f per frame written
(`labelled_fraction`, default CALVIN D's 5,124 windows over 512,077 frames): after each episode it
labels as many of the episode's completions, chosen at random, as that running count asks for
(allowed to run up to 5,000 frames' worth ahead while that many frames are still to come, so that a
burst of completions is not lost to a later lull), or every one when the agent has completed fewer.
To balance the tasks as CALVIN's windows are, the play loop draws each next task with weights that
favour the tasks completed least so far (updated between rounds of 8 episodes).

Writing is all or nothing (`PlayDatasetWriter`): an interrupted run leaves no dataset at
`output_root`, and re-running starts again from scratch (the data is the same for the same seed
whatever `workers`); an existing dataset is only replaced with `overwrite`. The command line is
`scripts/generate_play_data.py`.
"""

from __future__ import annotations

import multiprocessing
from collections import Counter
from pathlib import Path

import numpy as np
from tqdm import tqdm

from gym_calvin.data.dataset import LanguageWindow, PlayDatasetWriter
from gym_calvin.play.agent import check_language_windows, play_episode_job
from gym_calvin.protocol.task_specs import TASK_NAMES
from gym_calvin.sim.assets import SCENES

# CALVIN task_D_D training split: 5,124 language windows over 512,077 frames.
CALVIN_D_WINDOWS = 5124
CALVIN_D_FRAMES = 512077
CALVIN_D_WINDOWS_PER_FRAME = CALVIN_D_WINDOWS / CALVIN_D_FRAMES
DEFAULT_EPISODE_LENGTH = 1000  # our design: frames per play episode
# Our design: the task weights (`task_weights`) are updated from the completions so far after every
# round of this many episodes (a fixed number, so the data do not depend on --workers).
ROUND_EPISODES = 8
MAX_TASK_WEIGHT = 8.0
# Our design: labels may run ahead of --labelled-fraction by this many frames' worth of windows
# while at least as many frames are still to come (`windows_wanted`).
LEAD_FRAMES = 5000


def generate(
    output_root: str | Path,
    repo_id: str,
    *,
    scene: str = "D",
    num_frames: int | None = None,
    num_episodes: int | None = None,
    episode_length: int = DEFAULT_EPISODE_LENGTH,
    labelled_fraction: float = CALVIN_D_WINDOWS_PER_FRAME,
    language_windows: str = "calvin",
    action_mode: str = "relative",
    seed: int = 0,
    cameras: bool = True,
    workers: int = 1,
    overwrite: bool = False,
    progress: bool = True,
) -> Path:
    """Write a play dataset of `num_frames` frames (episodes of `episode_length`, the last one
    shorter) or of `num_episodes` episodes to `output_root`; returns its path."""
    if scene not in SCENES:
        raise ValueError(f"unknown scene {scene!r}; valid scenes: {', '.join(SCENES)}")
    if (num_frames is None) == (num_episodes is None):
        raise ValueError("give exactly one of num_frames and num_episodes")
    target = num_frames if num_frames is not None else num_episodes
    if not isinstance(target, int) or target < 1:
        raise ValueError(f"num_frames / num_episodes must be a positive int, got {target!r}")
    if not isinstance(episode_length, int) or episode_length < 1:
        raise ValueError(f"episode_length must be a positive int, got {episode_length!r}")
    if not 0.0 <= labelled_fraction <= 1.0:
        raise ValueError(f"labelled_fraction (windows per frame) must be in [0, 1], got {labelled_fraction}")
    check_language_windows(language_windows)
    if not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be a positive int, got {workers!r}")

    seeds = np.random.SeedSequence(seed)
    label_rng = np.random.default_rng(seeds.spawn(1)[0])
    bar = tqdm(total=target, unit="frame" if num_frames is not None else "episode", disable=not progress)
    pool = multiprocessing.get_context("spawn").Pool(workers) if workers > 1 else None
    try:
        with PlayDatasetWriter(
            output_root, repo_id, cameras=cameras, action_mode=action_mode, overwrite=overwrite
        ) as writer:
            done = frames = 0
            completed_tasks: Counter[str] = Counter()
            while done < target:
                # Episodes for the frames still missing (episodes cut short by a stuck scene leave some),
                # played ROUND_EPISODES at a time.
                if num_frames is not None:
                    remaining = target - done
                    lengths = [episode_length] * (remaining // episode_length)
                    lengths += [remaining % episode_length] if remaining % episode_length else []
                else:
                    lengths = [episode_length] * (target - done)
                for first in range(0, len(lengths), ROUND_EPISODES):
                    chunk = lengths[first : first + ROUND_EPISODES]
                    weights = task_weights(completed_tasks)
                    episode_seeds = seeds.spawn(len(chunk))
                    jobs = [
                        (scene, n, s, cameras, weights, language_windows)
                        for n, s in zip(chunk, episode_seeds, strict=True)
                    ]
                    for episode in pool.imap(play_episode_job, jobs) if pool else map(play_episode_job, jobs):
                        if episode.num_frames == 0:
                            continue
                        for i in range(episode.num_frames):
                            writer.add_frame({key: values[i] for key, values in episode.frames.items()})
                        step = episode.num_frames if num_frames is not None else 1
                        done += step
                        frames += episode.num_frames
                        # Frames still to come: exact when counting frames; else the mean episode so far.
                        to_come = target - done if num_frames is not None else (target - done) * frames // done
                        wanted = windows_wanted(labelled_fraction, frames, to_come, writer.num_windows)
                        writer.save_episode(windows=choose_windows(episode.windows, wanted, label_rng))
                        completed_tasks.update(task for _, task in episode.completed)
                        bar.update(step)
                        bar.set_postfix(windows=writer.num_windows)
    finally:
        if pool is not None:
            pool.terminate()
        bar.close()
    if progress:
        print(density_report(frames, writer.num_windows, sum(completed_tasks.values()), labelled_fraction))
    return Path(output_root)


def task_weights(completed: Counter[str]) -> dict[str, float]:
    """Weights for the play loop's task choice: the mean number of completions per task over the
    task's own (each +1), clipped to [1/MAX_TASK_WEIGHT, MAX_TASK_WEIGHT], so that tasks done rarely
    so far are chosen more often when they apply (CALVIN's windows are balanced across tasks)."""
    mean = sum(completed[task] for task in TASK_NAMES) / len(TASK_NAMES)
    return {
        task: float(np.clip((mean + 1) / (completed[task] + 1), 1 / MAX_TASK_WEIGHT, MAX_TASK_WEIGHT))
        for task in TASK_NAMES
    }


def windows_wanted(labelled_fraction: float, frames: int, frames_to_come: int, windows: int) -> int:
    """How many of its completions to label in the episode that brings the dataset to `frames`,
    `windows` written before it and about `frames_to_come` still to be generated: enough to keep
    up `labelled_fraction` windows per frame, and up to LEAD_FRAMES' worth of windows more while
    that many frames are still to come. Completions come in bursts: without the lead, a burst early
    on would be dropped and a lull later never made up (RESULTS.md, "Play data and the scripted
    agent"); the lead closes to none by the last episode. (With --num-episodes
    the frames to come are estimated from the mean episode so far: a last episode shorter than
    that can leave its shortfall's worth of windows above the asked density.)"""
    lead = labelled_fraction * min(frames_to_come, LEAD_FRAMES)
    return round(labelled_fraction * frames + lead) - windows


def choose_windows(windows: list[LanguageWindow], wanted: int, rng: np.random.Generator) -> list[LanguageWindow]:
    """`wanted` of `windows` at random (all of them if there are fewer, none if `wanted` < 1), in order."""
    if wanted >= len(windows):
        return list(windows)
    if wanted < 1:
        return []
    keep = np.sort(rng.choice(len(windows), size=wanted, replace=False))
    return [windows[i] for i in keep]


def density_report(frames: int, windows: int, completions: int, labelled_fraction: float) -> str:
    """What was labelled against what was asked (when the agent completes too few tasks, all are labelled)."""
    report = (
        f"{frames} frames, {completions} completed tasks, {windows} language windows: "
        f"{windows / frames:.4f} per frame (asked {labelled_fraction:.4f})"
    )
    if completions and windows == completions:
        report += "; every completed task is labelled"
    return report
