"""A learning curve: evaluate the saved checkpoints of a `lerobot-train` run on CALVIN.

    .venv/bin/python scripts/eval_checkpoints.py \\
        outputs/main/train_cpu_15000_relative_language_only_attempt_windows_math_attention --chains 50 --task-episodes 1

Each checkpoint (`checkpoints/<step>/pretrained_model`) runs the first N chains and, with
--task-episodes, every one of the 34 tasks through `lerobot-eval` (each skipped when it finished with
the same settings, recorded beside its folder; other settings than a finished one's stop the script
with the differences: `mdt_jobs.stage_settings`); the script prints the average length, SR(1) and
the single-task mean per training step, writes them to `<run>/learning_curve.json` and plots them
to `<run>/learning_curve.png`, against training minutes where --train-minutes gives the run's
training time (the main job does).
The work is `mdt_jobs.evaluation`'s.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from gym_calvin.protocol.results import DEFAULT_SEED
from mdt_jobs.evaluation import EvalSettings, learning_curve, plot_curve


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run", type=Path, help="a lerobot-train output_dir")
    parser.add_argument("--chains", type=int, default=50, help="first N of CALVIN's 1000 chains (from --eval-seed)")
    parser.add_argument("--task-episodes", type=int, default=0, help="episodes per task of the suite; 0: chains only")
    parser.add_argument("--suite", default="all_tasks", help="all_tasks (the 34) or a comma-separated list of tasks")
    parser.add_argument("--train-minutes", type=float, help="the run's training time: the plot's x axis")
    parser.add_argument("--scene", default="D")
    parser.add_argument("--cameras", action="store_true", help="the policy reads both cameras")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--eval-batch-size", type=int, default=2, help="parallel envs in lerobot-eval")
    parser.add_argument(
        "--video-size", type=int, default=EvalSettings.video_size, help="pixels of the evaluation videos' frames"
    )
    parser.add_argument("--eval-seed", type=int, default=DEFAULT_SEED, help="1500: validation chains 500-599")
    args = parser.parse_args(argv)
    settings = EvalSettings(
        args.scene, args.cameras, args.device, args.eval_batch_size, args.eval_seed, args.suite, args.video_size
    )
    curve = learning_curve(settings, args.run, args.chains, args.task_episodes, args.train_minutes)
    (args.run / "learning_curve.json").write_text(json.dumps(curve, indent=1) + "\n")
    plot_curve(curve, args.run / "learning_curve.png")
    print(f"curve: {args.run / 'learning_curve.json'}, plot: {args.run / 'learning_curve.png'}")


if __name__ == "__main__":
    main()
