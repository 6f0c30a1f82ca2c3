"""Measure how fast gym_calvin's env steps and where the time goes.

    python scripts/benchmark_env.py [--scene D] [--steps 300] [--state-steps 2000] [--cpu 0]

For each observation type (both cameras, static camera only, state only) it reports env steps/s
(end to end through `CalvinEnv.step`), the reset time, and the mean per-step time of the parts of a
step measured one by one: IK and motor commands, 8 physics substeps, task check (lights, scene
state, oracle), each camera, and state-observation assembly. `measure_env` returns the same as a
dict so that a project-wide benchmark can import it.
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np

from gym_calvin.env import CalvinEnv
from gym_calvin.protocol.tasks import is_task_done
from gym_calvin.sim.scene import SUBSTEPS
from gym_calvin.sim.scene_obs import to_rgb_order

CHAIN_INDEX = 0  # a fixed chain, so that runs are comparable
ACTION_SCALE = 0.3  # random relative actions, small enough to keep the arm over the desk


def _mean_ms(seconds: list[float]) -> float:
    return 1e3 * float(np.mean(seconds))


def measure_env(scene: str = "D", obs_type: str = "pixels_agent_pos", steps: int = 300, seed: int = 0) -> dict:
    """Steps/s, reset time and a per-part breakdown (ms per step) for one observation type."""
    env = CalvinEnv(scene=scene, task="long_horizon", obs_type=obs_type)
    rng = np.random.default_rng(seed)
    actions = rng.uniform(-ACTION_SCALE, ACTION_SCALE, size=(steps, 7)).astype(np.float32)
    actions[:, 6] = np.sign(actions[:, 6])
    try:
        env.reset(seed=seed, options={"chain_index": CHAIN_INDEX})  # builds the chain list once
        reset_s = []
        for _ in range(5):
            start = time.perf_counter()
            env.reset(seed=seed, options={"chain_index": CHAIN_INDEX})
            reset_s.append(time.perf_counter() - start)

        env.reset(seed=seed, options={"chain_index": CHAIN_INDEX})
        start = time.perf_counter()
        for action in actions:
            _, _, terminated, _, _ = env.step(action)
            if terminated:
                env.reset(seed=seed, options={"chain_index": CHAIN_INDEX})
        steps_per_s = steps / (time.perf_counter() - start)

        parts = {name: [] for name in ("ik", "physics", "task_check", "state_obs", "static_camera", "gripper_camera")}
        env.reset(seed=seed, options={"chain_index": CHAIN_INDEX})
        start_state = env.scene_state()
        for action in actions:
            clock = time.perf_counter()
            env.robot.apply_relative(action.astype(np.float64))
            parts["ik"].append(time.perf_counter() - clock)
            clock = time.perf_counter()
            for _ in range(SUBSTEPS):
                env.physics.stepSimulation()
            parts["physics"].append(time.perf_counter() - clock)
            clock = time.perf_counter()
            env.tabletop.update_lights()
            is_task_done(env.current_subtask, start_state, env.scene_state())
            parts["task_check"].append(time.perf_counter() - clock)
            clock = time.perf_counter()
            env.robot.robot_obs().astype(np.float32)
            to_rgb_order(env.scene_obs(), scene).astype(np.float32)
            parts["state_obs"].append(time.perf_counter() - clock)
            if obs_type != "state":
                clock = time.perf_counter()
                env.render_static()
                parts["static_camera"].append(time.perf_counter() - clock)
            if obs_type == "pixels_agent_pos":
                clock = time.perf_counter()
                env.render_gripper()
                parts["gripper_camera"].append(time.perf_counter() - clock)
    finally:
        env.close()
    return {
        "scene": scene,
        "obs_type": obs_type,
        "steps": steps,
        "steps_per_s": steps_per_s,
        "reset_ms": _mean_ms(reset_s),
        "ms_per_step": {name: _mean_ms(values) for name, values in parts.items() if values},
    }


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
