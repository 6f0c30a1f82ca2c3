"""gym_calvin in CALVIN's own scenes against calvin_env itself, side by side from the same state.

Runs in a Python where calvin_env (with hydra-core and omegaconf) and gym_calvin are importable:

    python scripts/calvin_parity.py --calvin-env ~/calvin/calvin_env --renderer tiny
    python scripts/calvin_parity.py --calvin-env ~/calvin/calvin_env --renderer egl --json parity_egl.json

Both envs are built for scene D with calvin_env's longer-finger Panda and its static and gripper
cameras, reset to the physical start state of evaluation chain 0, and compared:
- robot_obs and scene_obs after the reset (max abs difference);
- the static and gripper images (mean absolute pixel difference, 0-255);
- 50 random relative actions: the tcp's distance and the untouched blocks' displacement;
- a scripted push and a grasp-and-lift, driven by a waypoint controller on calvin_env and the same
  actions replayed in gym_calvin: the moved blocks' distance;
- each env's steps per second alone, both cameras rendered (run it on an otherwise idle core).
It prints each figure with its tolerance and exits 1 if one is exceeded.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from gym_calvin.env import CalvinEnv
from gym_calvin.protocol.chains import get_sequences
from gym_calvin.protocol.scene_states import calvin_state_rng, initial_scene_obs
from gym_calvin.sim.state import BLOCK_COLORS  # scene D's scene_obs lists the blocks in this order

TOLERANCES = {
    "robot_obs": 1e-5,
    "scene_obs": 1e-5,
    "static_image": 1.0,
    "gripper_image": 1.0,
    "random_tcp_m": 1e-3,
    "random_untouched_blocks_m": 2e-4,
    "push_block_m": 3e-3,
    "lift_block_m": 3e-3,
}
MOVED = 1e-3  # m: a block that moved more than this in calvin_env counts as touched


def make_calvin_env(root: Path, use_egl: bool):
    """calvin_env's PlayTableSimEnv for scene D as CALVIN's evaluation configures it."""
    import calvin_env.envs.play_table_env as play_table_env
    import hydra
    from omegaconf import OmegaConf

    play_table_env.get_git_commit_hash = lambda *_: "unknown"  # an exported tree has no .git

    def load(relative):
        config = OmegaConf.load(root / "conf" / relative)
        config.pop("defaults", None)
        return config

    config = OmegaConf.create(
        {
            "data_path": str(root / "data"),
            "use_vr": False,
            "robot": OmegaConf.merge(load("robot/panda.yaml"), load("robot/panda_longer_finger.yaml")),
            "scene": load("scene/calvin_scene_D.yaml"),
            "cameras": {"static": load("cameras/cameras/static.yaml"), "gripper": load("cameras/cameras/gripper.yaml")},
            "env": load("env/play_table_env.yaml"),
        }
    )
    config.env.use_egl = use_egl
    config.env.show_gui = False
    OmegaConf.resolve(config)
    return hydra.utils.instantiate(config.env, use_scene_info=True)


def block_positions(scene_obs: np.ndarray) -> np.ndarray:
    return np.asarray(scene_obs)[6:].reshape(3, 6)[:, :3]


class Pair:
    """calvin_env and gym_calvin stepped with the same actions."""

    def __init__(self, root: Path, renderer: str):
        self.calvin = make_calvin_env(root, use_egl=renderer == "egl")
        self.ours = CalvinEnv(task="free_play", calvin_env_path=str(root), renderer=renderer)

    def close(self):
        self.ours.close()
        self.calvin.close()
        self.calvin.ownsPhysicsClient = False  # its __del__ would disconnect a second time

    def reset(self, scene_obs: np.ndarray):
        self.calvin_obs = self.calvin.reset(scene_obs=scene_obs)
        self.ours_obs, _ = self.ours.reset(options={"scene_obs": scene_obs})

    def step(self, action: np.ndarray):
        self.calvin_obs, *_ = self.calvin.step(action)
        self.ours_obs, *_ = self.ours.step(action)

    def states(self):
        return (
            (np.asarray(self.calvin_obs["robot_obs"]), self.ours.robot_obs()),
            (np.asarray(self.calvin_obs["scene_obs"]), self.ours.scene_obs()),
        )

    def image_difference(self, camera: str) -> float:
        theirs = self.calvin_obs["rgb_obs"][f"rgb_{camera}"].astype(np.int16)
        ours = self.ours_obs["pixels"][camera].astype(np.int16)
        return float(np.abs(theirs - ours).mean())


def waypoint_actions(pair: Pair, waypoints, steps_per_waypoint: int = 40) -> list[np.ndarray]:
    """Relative actions that move calvin_env's tcp through (xyz, gripper) waypoints; each is also
    stepped in gym_calvin. Returns the actions."""
    actions = []
    for target, gripper in waypoints:
        for _ in range(steps_per_waypoint):
            tcp = np.asarray(pair.calvin_obs["robot_obs"][:3])
            delta = np.clip((np.asarray(target) - tcp) / 0.02, -1.0, 1.0)
            action = np.r_[delta, 0.0, 0.0, 0.0, gripper]
            pair.step(action)
            actions.append(action)
    return actions


def measure(root: Path, renderer: str, random_steps: int, seed: int) -> dict:
    state, _ = get_sequences()[0]
    start = initial_scene_obs(state, "D", calvin_state_rng(state))
    figures = {}
    pair = Pair(root, renderer)
    pair.reset(start)
    (robot_c, robot_o), (scene_c, scene_o) = pair.states()
    figures["robot_obs"] = float(np.abs(robot_c - robot_o).max())
    figures["scene_obs"] = float(np.abs(scene_c - scene_o).max())
    figures["static_image"] = pair.image_difference("static")
    figures["gripper_image"] = pair.image_difference("gripper")

    rng = np.random.default_rng(seed)
    tcp, blocks_moved, untouched = 0.0, np.zeros(3), []
    began = time.perf_counter()
    for _ in range(random_steps):
        action = np.r_[rng.uniform(-1, 1, 6), 1.0 if rng.random() < 0.5 else -1.0]
        pair.step(action)
        (robot_c, robot_o), (scene_c, scene_o) = pair.states()
        tcp = max(tcp, float(np.linalg.norm(robot_c[:3] - robot_o[:3])))
        moved = np.linalg.norm(block_positions(scene_c) - block_positions(start), axis=1)
        blocks_moved = np.maximum(blocks_moved, moved)
        untouched.append(np.linalg.norm(block_positions(scene_c) - block_positions(scene_o), axis=1))
    seconds = time.perf_counter() - began
    figures["random_tcp_m"] = tcp
    still = blocks_moved < MOVED
    figures["random_untouched_blocks_m"] = float(np.max(np.array(untouched)[:, still])) if still.any() else 0.0
    figures["paired_steps_per_s"] = random_steps / seconds

    pair.close()

    table_block = next(i for i, color in enumerate(BLOCK_COLORS) if state[f"{color}_block"] == "table")
    for name, plan in (("push_block_m", push_plan), ("lift_block_m", lift_plan)):
        # A fresh pair: calvin_env keeps Bullet's contact cache across resets, gym_calvin rebuilds
        # its world at every reset, so both start without history only in a new env.
        pair = Pair(root, renderer)
        pair.reset(start)
        block = block_positions(start)[table_block]
        waypoint_actions(pair, plan(block))
        (_, _), (scene_c, scene_o) = pair.states()
        figures[name] = float(np.linalg.norm(block_positions(scene_c) - block_positions(scene_o), axis=1).max())
        figures[name.replace("_m", "_moved_m")] = float(np.linalg.norm(block_positions(scene_c)[table_block] - block))
        pair.close()
    return figures


def steps_per_second(root: Path, renderer: str, steps: int, seed: int) -> dict:
    """Each env alone, both cameras rendered at every step, the same random actions."""
    state, _ = get_sequences()[0]
    start = initial_scene_obs(state, "D", calvin_state_rng(state))
    actions = np.random.default_rng(seed).uniform(-1, 1, (steps, 7))
    actions[:, 6] = np.where(actions[:, 6] < 0, -1.0, 1.0)  # calvin_env takes only -1 or 1
    rates = {}
    calvin = make_calvin_env(root, use_egl=renderer == "egl")
    calvin.reset(scene_obs=start)
    began = time.perf_counter()
    for action in actions:
        calvin.step(action)
    rates["calvin_env_steps_per_s"] = steps / (time.perf_counter() - began)
    calvin.close()
    calvin.ownsPhysicsClient = False
    ours = CalvinEnv(task="free_play", calvin_env_path=str(root), renderer=renderer)
    ours.reset(options={"scene_obs": start})
    began = time.perf_counter()
    for action in actions:
        ours.step(action)
    rates["gym_calvin_steps_per_s"] = steps / (time.perf_counter() - began)
    ours.close()
    rates["speed_ratio"] = rates["gym_calvin_steps_per_s"] / rates["calvin_env_steps_per_s"]
    return rates


def push_plan(block: np.ndarray):
    """Down beside the block's -x side, then push it 12 cm towards +x."""
    x, y, z = block
    return [
        ((x - 0.07, y, z + 0.1), 1.0),
        ((x - 0.07, y, z), -1.0),
        ((x + 0.05, y, z), -1.0),
        ((x + 0.05, y, z + 0.1), -1.0),
    ]


def lift_plan(block: np.ndarray):
    """Above the block with the gripper open, down, close, lift 10 cm."""
    x, y, z = block
    return [((x, y, z + 0.1), 1.0), ((x, y, z - 0.005), 1.0), ((x, y, z - 0.005), -1.0), ((x, y, z + 0.1), -1.0)]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--calvin-env", type=Path, required=True, help="the calvin_env checkout (its conf/ and data/)")
    parser.add_argument("--renderer", choices=("tiny", "egl"), default="tiny")
    parser.add_argument("--random-steps", type=int, default=50)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--speed-steps", type=int, default=100, help="steps of each env alone for steps/s (0: none)")
    parser.add_argument("--json", type=Path, help="also write the figures here")
    args = parser.parse_args(argv)
    root = args.calvin_env.expanduser().resolve()
    figures = measure(root, args.renderer, args.random_steps, args.seed)
    if args.speed_steps:
        figures.update(steps_per_second(root, args.renderer, args.speed_steps, args.seed))
    failed = [name for name, limit in TOLERANCES.items() if not figures[name] <= limit]
    for name, value in figures.items():
        limit = TOLERANCES.get(name)
        verdict = "" if limit is None else ("ok" if name not in failed else "OVER") + f" (<= {limit:g})"
        print(f"{name:28s} {value:12.6g}  {verdict}")
    if args.json:
        args.json.write_text(json.dumps({"renderer": args.renderer, "figures": figures, "failed": failed}, indent=2))
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
