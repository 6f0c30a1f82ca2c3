"""Generate CALVIN-style play data with the scripted play agent, as a gym_calvin play dataset.

    calvin-play-data --output-root data/calvin_play_D --repo-id local/calvin_play_D \\
        --scene D --num-frames 60000 --state-only --workers 2

What the data holds and how its sparse language is drawn: `gym_calvin.play.generate`.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from gym_calvin.play.agent import LANGUAGE_WINDOWS
from gym_calvin.play.generate import CALVIN_D_WINDOWS_PER_FRAME, DEFAULT_EPISODE_LENGTH, generate
from gym_calvin.sim.action_modes import ACTION_MODES
from gym_calvin.sim.assets import SCENES
from gym_calvin.sim.calvin_checkout import use_checkout_for_this_job


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--output-root", required=True, type=Path, help="directory of the new dataset")
    parser.add_argument("--repo-id", required=True, help="LeRobot repo id, e.g. local/calvin_play_D")
    parser.add_argument("--scene", choices=SCENES, default="D")
    size = parser.add_mutually_exclusive_group(required=True)
    size.add_argument("--num-frames", type=int, help="total frames")
    size.add_argument("--num-episodes", type=int, help="number of play episodes")
    parser.add_argument("--episode-length", type=int, default=DEFAULT_EPISODE_LENGTH, help="frames per play episode")
    parser.add_argument(
        "--labelled-fraction",
        type=float,
        default=CALVIN_D_WINDOWS_PER_FRAME,
        help="expected language windows per frame (default: CALVIN D's 5124/512077)",
    )
    parser.add_argument(
        "--language-windows",
        choices=LANGUAGE_WINDOWS,
        default="calvin",
        help="what a completed task's window covers: CALVIN's last 64 frames, or also the agent's whole attempt",
    )
    parser.add_argument(
        "--action-mode",
        choices=tuple(ACTION_MODES),
        default="relative",
        help="the env action mode of the action column: CALVIN's rel_actions, or the absolute tool pose (Euler "
        "angles, or absolute_rotvec: a rotation vector)",
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--state-only", action="store_true", help="no cameras: state, env state and actions only")
    parser.add_argument("--workers", type=int, default=1, help="processes generating episodes")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing dataset at --output-root")
    parser.add_argument("--calvin-env", help="a calvin_env checkout: play in CALVIN's own scene (README)")
    args = parser.parse_args(argv)
    try:
        if args.calvin_env:
            use_checkout_for_this_job(args.calvin_env)
        root = generate(
            args.output_root,
            args.repo_id,
            scene=args.scene,
            num_frames=args.num_frames,
            num_episodes=args.num_episodes,
            episode_length=args.episode_length,
            labelled_fraction=args.labelled_fraction,
            language_windows=args.language_windows,
            action_mode=args.action_mode,
            seed=args.seed,
            cameras=not args.state_only,
            workers=args.workers,
            overwrite=args.overwrite,
        )
    except (ValueError, FileExistsError) as error:  # CheckoutError is a ValueError
        parser.error(str(error))
    print(f"wrote {root}")
