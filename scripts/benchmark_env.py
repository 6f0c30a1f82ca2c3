"""Measure how fast gym_calvin's env steps and where the time goes.

    python scripts/benchmark_env.py [--scene D] [--steps 300] [--state-steps 2000] [--cpu 0] [--renderers tiny egl]
        [--goal-chains 100] [--goal-seed 1000]

For each observation type (both cameras, static camera only, state only) it prints env steps/s,
the reset time and the mean per-step time of each part of a step (`gym_calvin.env_benchmark`);
with several renderers, the camera observations once per renderer, one after the other in this
process (PyBullet's `egl` needs an EGL driver: a GPU's, or Mesa's software one on a CPU). With
TinyRenderer the camera observations run twice, the static camera layered over its once-rendered
fixed geometry (the env's default, `gym_calvin.sim.camera`) and rendered in full every frame.
`--goal-chains N` also times image-goal evaluation's goal rendering on the first N chains of
`--goal-seed` (`measure_goal_resets`).
"""

from __future__ import annotations

import argparse
import json
import os

from gym_calvin.env import RENDERERS
from gym_calvin.env_benchmark import measure_env, measure_goal_resets
from gym_calvin.protocol.results import DEFAULT_SEED


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--scene", default="D")
    parser.add_argument("--steps", type=int, default=300, help="steps with cameras")
    parser.add_argument("--state-steps", type=int, default=2000, help="steps without cameras")
    parser.add_argument("--cpu", type=int, default=None, help="pin the process to this CPU core")
    parser.add_argument("--renderers", nargs="+", choices=RENDERERS, default=["tiny"], help="camera renderers")
    parser.add_argument("--goal-chains", type=int, default=0, help="chains to time image-goal resets on")
    parser.add_argument("--goal-seed", type=int, default=DEFAULT_SEED, help="lerobot-eval's --seed of those chains")
    args = parser.parse_args()
    if args.cpu is not None:
        os.sched_setaffinity(0, {args.cpu})
    layerings = {"tiny": (True, False), "egl": (False,)}
    results = [
        measure_env(args.scene, obs_type, args.steps, renderer=renderer, layered=layered)
        for renderer in args.renderers
        for obs_type in ("pixels_agent_pos", "pixels_static")
        for layered in layerings[renderer]
    ]
    results.append(measure_env(args.scene, "state", args.state_steps))
    for result in results:
        breakdown = ", ".join(f"{k} {v:.2f}" for k, v in result["ms_per_step"].items())
        print(
            f"{result['obs_type']:>16} ({result['renderer']}"
            f"{', layered' if result['layered_static_camera'] else ''}): {result['steps_per_s']:7.1f} steps/s, "
            f"reset {result['reset_ms']:.2f} ms | ms/step: {breakdown}"
        )
    if args.goal_chains:
        goals = measure_goal_resets(args.goal_chains, args.goal_seed, args.scene)
        print(
            f"image-goal resets, {goals['chains']} chains from seed {goals['seed']}: reset {goals['reset_s']:.2f} s "
            f"(max {goals['reset_max_s']:.2f}), all five goals {goals['five_goals_s']:.2f} s per chain, "
            f"{goals['goals_reached']} of {goals['goals']} goals reached"
        )
        results.append(goals)
    print(json.dumps(results))


if __name__ == "__main__":
    main()
