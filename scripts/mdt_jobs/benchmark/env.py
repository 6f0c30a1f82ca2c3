"""How fast gym_calvin's env steps and where the time goes (`scripts/benchmark_env.py`, and the env
section of `scripts/benchmark.py`).

    python scripts/benchmark_env.py [--scene D] [--steps 300] [--state-steps 2000] [--cpu 0] [--renderers tiny egl]
        [--goal-chains 100] [--goal-seed 1000]

For one observation type (both cameras, static camera only, state only) `measure_env` reports env
steps/s (end to end through `CalvinEnv.step`), the reset time, and the mean per-step time of the parts
of a step measured one by one: IK and motor commands, 8 physics substeps, task check (lights, scene
state, oracle), each camera, and state-observation assembly. `measure_vector_env` gives the total
steps/s of several envs in gymnasium's AsyncVectorEnv. `measure_goal_resets` times image-goal
evaluation's goal rendering over the chains lerobot-eval runs.

The command line measures every observation type; with several renderers, the camera observations
once per renderer, one after the other in this process (PyBullet's `egl` needs an EGL driver: a
GPU's, or Mesa's software one on a CPU). With TinyRenderer the camera observations run twice, the
static camera layered over its once-rendered fixed geometry (the env's default, `gym_calvin.sim.camera`)
and rendered in full every frame. `--goal-chains N` also times image-goal evaluation's goal rendering
on the first N chains of `--goal-seed` (`measure_goal_resets`).
"""

from __future__ import annotations

import argparse
import json
import os
import time

import gymnasium as gym
import numpy as np

from gym_calvin.env import RENDERERS, CalvinEnv
from gym_calvin.goal_images import GoalRenderer, make_calvin_env
from gym_calvin.protocol.chains import LONG_HORIZON
from gym_calvin.protocol.results import DEFAULT_SEED
from gym_calvin.protocol.tasks import is_task_done
from gym_calvin.sim.scene import SUBSTEPS
from gym_calvin.sim.scene_obs import to_rgb_order

CHAIN_INDEX = 0  # a fixed chain, so that runs are comparable
ACTION_SCALE = 0.3  # random relative actions, small enough to keep the arm over the desk


def _mean_ms(seconds: list[float]) -> float:
    return 1e3 * float(np.mean(seconds))


def measure_env(
    scene: str = "D",
    obs_type: str = "pixels_agent_pos",
    steps: int = 300,
    seed: int = 0,
    renderer: str = "tiny",
    layered: bool | None = None,
) -> dict:
    """Steps/s, reset time and a per-part breakdown (ms per step) for one observation type;
    `layered` False renders the static camera in full every frame (None: the renderer's default)."""
    env = CalvinEnv(scene=scene, task="long_horizon", obs_type=obs_type, renderer=renderer)
    if layered is not None:
        env.static_camera.layered = layered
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
            _, _, terminated, truncated, _ = env.step(action)
            if terminated or truncated:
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
        "renderer": renderer,
        "layered_static_camera": env.static_camera.layered if obs_type != "state" else None,
        "steps": steps,
        "steps_per_s": steps_per_s,
        "reset_ms": _mean_ms(reset_s),
        "ms_per_step": {name: _mean_ms(values) for name, values in parts.items() if values},
    }


OBS_TYPES = {"both_cameras": "pixels_agent_pos", "static_camera": "pixels_static", "state_only": "state"}


def _make_env(obs_type: str):
    def make():
        return CalvinEnv(obs_type=obs_type)

    return make


def measure_vector_env(n_envs: int, obs_type: str, steps: int) -> dict:
    """Total env steps/s of n_envs CalvinEnvs in gymnasium's AsyncVectorEnv (one process each)."""
    envs = gym.vector.AsyncVectorEnv([_make_env(obs_type) for _ in range(n_envs)])
    try:
        envs.reset(seed=0)
        rng = np.random.default_rng(0)
        envs.step(rng.uniform(-1, 1, size=(n_envs, 7)).astype(np.float32))  # warm-up
        start = time.perf_counter()
        for _ in range(steps):
            envs.step(rng.uniform(-1, 1, size=(n_envs, 7)).astype(np.float32))
        seconds = time.perf_counter() - start
    finally:
        envs.close()
    return {"n_envs": n_envs, "vector_steps": steps, "env_steps_per_s": n_envs * steps / seconds}


def measure_env_section(steps: int, state_steps: int, vector_steps: int) -> dict:
    """`measure_env` for each observation type, then 1 and 2 envs in parallel with both cameras."""
    result = {
        name: measure_env(obs_type=obs_type, steps=state_steps if obs_type == "state" else steps)
        for name, obs_type in OBS_TYPES.items()
    }
    result["parallel_both_cameras"] = [measure_vector_env(n, "pixels_agent_pos", vector_steps) for n in (1, 2)]
    return result


def measure_goal_resets(chains: int = 100, seed: int = DEFAULT_SEED, scene: str = "D") -> dict:
    """Image-goal evaluation's goal rendering on the chains of seeds seed, seed + 1, ... (lerobot-eval's
    chains from `--seed`): the env's reset, which renders the first subtask's goal, and, for the chain
    a policy finishes, all five goals (`GoalRenderer.render`, from the same start state), the most a
    chain can render. Both cameras, as an image-goal policy observes."""
    env = make_calvin_env(goal_type="image", scene=scene, task=LONG_HORIZON, obs_type="pixels_agent_pos")
    renderer = GoalRenderer(scene, env.unwrapped.renderer)
    reset_s, chain_s, reached = [], [], 0
    try:
        for index in range(chains):
            start = time.perf_counter()
            env.reset(seed=seed + index)
            reset_s.append(time.perf_counter() - start)
            calvin = env.unwrapped
            rng = np.random.default_rng(seed + index)
            start = time.perf_counter()
            _, done = renderer.render(calvin.subtasks, calvin.scene_obs(), calvin.robot_obs(), rng)
            chain_s.append(time.perf_counter() - start)
            reached += sum(done)
    finally:
        renderer.close()
        env.close()
    return {
        "scene": scene,
        "chains": chains,
        "seed": seed,
        "reset_s": float(np.mean(reset_s)),
        "reset_max_s": float(np.max(reset_s)),
        "five_goals_s": float(np.mean(chain_s)),
        "goals_reached": reached,
        "goals": 5 * chains,
    }


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scene", default="D")
    parser.add_argument("--steps", type=int, default=300, help="steps with cameras")
    parser.add_argument("--state-steps", type=int, default=2000, help="steps without cameras")
    parser.add_argument("--cpu", type=int, default=None, help="pin the process to this CPU core")
    parser.add_argument("--renderers", nargs="+", choices=RENDERERS, default=["tiny"], help="camera renderers")
    parser.add_argument("--goal-chains", type=int, default=0, help="chains to time image-goal resets on")
    parser.add_argument("--goal-seed", type=int, default=DEFAULT_SEED, help="lerobot-eval's --seed of those chains")
    args = parser.parse_args(argv)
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
