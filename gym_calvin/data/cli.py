"""Convert a split of the real CALVIN dataset to a gym_calvin play dataset (LeRobotDataset v3).

    calvin-convert --input /data/task_D_D/training \
        --output-root /data/lerobot/calvin_d_training --repo-id user/calvin_d_training

`--input` is a CALVIN split directory (`training/`, `validation/` or one of the debug dataset's);
what the conversion does is described in `gym_calvin.data.convert`.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from gym_calvin.data.convert import convert
from gym_calvin.sim.action_modes import ACTION_MODES
from gym_calvin.sim.assets import SCENES


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--input", type=Path, required=True, help="a CALVIN split, e.g. task_D_D/training")
    parser.add_argument("--output-root", type=Path, required=True, help="directory of the new dataset")
    parser.add_argument("--repo-id", required=True, help="dataset name, e.g. user/calvin_d_training")
    parser.add_argument("--depth", action="store_true", help="also store depth_static and depth_gripper")
    parser.add_argument("--max-episodes", type=int, default=None, help="convert only the first N segments")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing dataset at --output-root")
    parser.add_argument(
        "--scene",
        choices=SCENES,
        default=None,
        help="force the scene of every frame instead of scene_info.npy (task_D_D downloads whose scene_info.npy "
        "names A need D); a scene_info.npy that disagrees with it or with the split's folder name is warned about",
    )
    parser.add_argument(
        "--action-mode",
        choices=tuple(ACTION_MODES),
        default="relative",
        help="the env action mode of the action column: CALVIN's rel_actions, or its absolute actions (Euler "
        "angles, or absolute_rotvec: a rotation vector)",
    )
    args = parser.parse_args(argv)
    try:
        summary = convert(
            args.input,
            args.output_root,
            args.repo_id,
            depth=args.depth,
            max_episodes=args.max_episodes,
            overwrite=args.overwrite,
            scene=args.scene,
            action_mode=args.action_mode,
        )
    except (FileNotFoundError, FileExistsError, ValueError) as exc:
        sys.exit(f"error: {exc}")
    print(f"wrote {args.output_root}: {summary}")
