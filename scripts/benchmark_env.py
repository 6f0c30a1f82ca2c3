"""Measure how fast gym_calvin's env steps and where the time goes.

    python scripts/benchmark_env.py [--scene D] [--steps 300] [--state-steps 2000] [--cpu 0]

For each observation type (both cameras, static camera only, state only) it prints env steps/s,
the reset time and the mean per-step time of each part of a step (`gym_calvin.env_benchmark`).
"""

from __future__ import annotations

import argparse
import json
import os

from gym_calvin.env_benchmark import measure_env


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--scene", default="D")
    parser.add_argument("--steps", type=int, default=300, help="steps with cameras")
    parser.add_argument("--state-steps", type=int, default=2000, help="steps without cameras")
    parser.add_argument("--cpu", type=int, default=None, help="pin the process to this CPU core")
    args = parser.parse_args()
    if args.cpu is not None:
        os.sched_setaffinity(0, {args.cpu})
    results = [
        measure_env(args.scene, "pixels_agent_pos", args.steps),
        measure_env(args.scene, "pixels_static", args.steps),
        measure_env(args.scene, "state", args.state_steps),
    ]
    for result in results:
        breakdown = ", ".join(f"{k} {v:.2f}" for k, v in result["ms_per_step"].items())
        print(
            f"{result['obs_type']:>16}: {result['steps_per_s']:7.1f} steps/s, reset {result['reset_ms']:.2f} ms"
            f" | ms/step: {breakdown}"
        )
    print(json.dumps(results))


if __name__ == "__main__":
    main()
