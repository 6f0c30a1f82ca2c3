"""gym_calvin in CALVIN's own scenes against calvin_env itself, side by side from the same state.

Runs in a Python where calvin_env (with hydra-core and omegaconf) and gym_calvin are importable. Only
`--replay` needs LeRobot: `--record` and `--oracle-pairs` run in calvin_env's own Python with gymnasium and
tqdm added (`pip install gymnasium tqdm`) and the repository on the path (`PYTHONPATH=.` from its root):

    python scripts/calvin_parity.py --calvin-env ~/calvin/calvin_env --renderer tiny
    python scripts/calvin_parity.py --calvin-env ~/calvin/calvin_env --renderer egl --json parity_egl.json
    PYTHONPATH=. python scripts/calvin_parity.py --calvin-env ~/calvin/calvin_env --record recorded  # calvin_env's
    python scripts/calvin_parity.py --calvin-env ~/calvin/calvin_env --replay recorded   # in ours

Both envs are built for scene D with calvin_env's longer-finger Panda and its static and gripper
cameras, reset to the physical start state of evaluation chain 0, and compared:
- robot_obs and scene_obs after the reset (max abs difference);
- the static and gripper images (mean absolute pixel difference, 0-255);
- 50 random relative actions: the tcp's distance and the untouched blocks' displacement;
- a scripted push and a grasp-and-lift, driven by a waypoint controller on calvin_env and the same
  actions replayed in gym_calvin: the moved blocks' distance;
- each env's steps per second alone, both cameras rendered (run it on an otherwise idle core).
It prints each figure with its tolerance and exits 1 if one is exceeded. `--record` writes two
episodes recorded in calvin_env (random actions, the push) in the layout of CALVIN's dataset;
`--replay` converts them with gym_calvin's converter and replays their actions in gym_calvin.
`--oracle-pairs N` draws N random pairs of scene snapshots and counts, per task, where gym_calvin's
oracles and CALVIN's own Tasks (the snapshots translated into CALVIN's info dicts) disagree.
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
from gym_calvin.sim.state import (  # scene D's scene_obs lists the blocks in BLOCK_COLORS' order
    BLOCK_COLORS,
)
from mdt_jobs.calvin_oracles import oracle_pairs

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


def tolerances(figures: dict) -> dict:
    """The bound of each figure present: the replay's tcp as the random actions', its blocks as a push."""
    bounds = dict(TOLERANCES, oracle_differing_pairs=0)
    for name in figures:
        if name.startswith("replay_"):
            bounds[name] = TOLERANCES["random_tcp_m"] if name.endswith("tcp_m") else TOLERANCES["push_block_m"]
    return {name: bound for name, bound in bounds.items() if name in figures}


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


STEPS_PER_WAYPOINT = 40


def toward(tcp, target, gripper: float) -> np.ndarray:
    """The relative action that moves the tcp straight towards target (at most 2 cm a step)."""
    return np.r_[np.clip((np.asarray(target) - np.asarray(tcp)) / 0.02, -1.0, 1.0), 0.0, 0.0, 0.0, gripper]


def waypoint_actions(pair: Pair, waypoints) -> list[np.ndarray]:
    """Relative actions that move calvin_env's tcp through (xyz, gripper) waypoints; each is also
    stepped in gym_calvin. Returns the actions."""
    actions = []
    for target, gripper in waypoints:
        for _ in range(STEPS_PER_WAYPOINT):
            action = toward(pair.calvin_obs["robot_obs"][:3], target, gripper)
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
    figures["random_blocks_m"] = float(np.max(untouched))  # touched ones included
    figures["random_blocks_moved_m"] = float(blocks_moved.max())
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


def record_split(root: Path, split_dir: Path, renderer: str, seed: int) -> None:
    """Two episodes recorded in calvin_env in the layout of CALVIN's dataset (docs/calvin.md): random
    relative actions, then the scripted push, with scene_info.npy and overlapping language windows."""
    state, _ = get_sequences()[0]
    # The dataset stores float32: a start state and actions it holds exactly replay exactly.
    start = initial_scene_obs(state, "D", calvin_state_rng(state)).astype(np.float32).astype(np.float64)
    table_block = next(i for i, color in enumerate(BLOCK_COLORS) if state[f"{color}_block"] == "table")
    rng = np.random.default_rng(seed)
    random_actions = [np.r_[rng.uniform(-1, 1, 6), 1.0 if rng.random() < 0.5 else -1.0] for _ in range(80)]
    push = push_plan(block_positions(start)[table_block])
    plans = {"random": random_actions, "push": [waypoint for waypoint in push for _ in range(STEPS_PER_WAYPOINT)]}
    split_dir.mkdir(parents=True, exist_ok=True)
    frame_id, bounds = 0, []
    for episode, plan in plans.items():
        # A new calvin_env per episode: gym_calvin's episodes start in a new world too.
        env = make_calvin_env(root, use_egl=renderer == "egl")
        obs = env.reset(scene_obs=start)
        first = frame_id
        for step in plan:
            action = step if episode == "random" else toward(obs["robot_obs"][:3], *step)
            action = action.astype(np.float32).astype(np.float64)
            robot = env.robot  # calvin_env's absolute action: the target pose the relative one leads to
            absolute = np.r_[robot.target_pos + action[:3] * 0.02, robot.target_orn + action[3:6] * 0.05, action[6]]
            np.savez_compressed(
                split_dir / f"episode_{frame_id:07d}.npz",
                rgb_static=obs["rgb_obs"]["rgb_static"],
                rgb_gripper=obs["rgb_obs"]["rgb_gripper"],
                robot_obs=np.asarray(obs["robot_obs"]),
                scene_obs=np.asarray(obs["scene_obs"]),
                actions=absolute,
                rel_actions=action,
            )
            obs, *_ = env.step(action)
            frame_id += 1
        bounds.append((first, frame_id - 1))
        env.close()
        env.ownsPhysicsClient = False
    np.save(split_dir / "ep_start_end_ids.npy", np.array(bounds))
    np.save(split_dir / "scene_info.npy", {"calvin_scene_D": [0, frame_id - 1]}, allow_pickle=True)
    # CALVIN's windows (first id, last id inclusive) overlap: two in the random episode share 20
    # frames; the push's is its stroke along x, the plan's third waypoint.
    (random_first, _), (push_first, _) = bounds
    stroke, color = push_first + 2 * STEPS_PER_WAYPOINT, BLOCK_COLORS[table_block]
    windows = [
        (random_first, random_first + 39, "random", "move the arm around"),
        (random_first + 20, random_first + 54, "random", "wave the gripper about"),
        (stroke, stroke + STEPS_PER_WAYPOINT - 1, f"push_{color}_block_right", f"push the {color} block right"),
    ]
    annotations = {
        "language": {"ann": [w[3] for w in windows], "task": [w[2] for w in windows]},
        "info": {"indx": [(w[0], w[1]) for w in windows]},
    }
    (split_dir / "lang_annotations").mkdir(exist_ok=True)
    np.save(split_dir / "lang_annotations" / "auto_lang_ann.npy", annotations, allow_pickle=True)


def replay_split(root: Path, split_dir: Path, output_root: Path) -> dict:
    """Convert a recorded split with gym_calvin's converter, then replay each episode's actions in
    gym_calvin from its first frame (the scene as stored, the robot in its neutral pose, where the
    recording's reset put it): the largest tcp and block distances to the recording."""
    from lerobot.datasets import LeRobotDataset

    from gym_calvin.data.convert import convert
    from gym_calvin.sim.scene_obs import from_rgb_order

    convert(split_dir, output_root, "local/calvin_env_recording", overwrite=True)
    dataset = LeRobotDataset("local/calvin_env_recording", root=output_root)
    env = CalvinEnv(task="free_play", obs_type="state", calvin_env_path=str(root))
    episodes = dataset.meta.episodes
    figures = {}
    for episode in range(dataset.meta.total_episodes):
        begin, end = int(episodes["dataset_from_index"][episode]), int(episodes["dataset_to_index"][episode])
        frames = [dataset.hf_dataset[i] for i in range(begin, end)]
        state = lambda f, key: np.asarray(f[key], dtype=np.float64)  # noqa: E731
        observation, _ = env.reset(
            options={"scene_obs": from_rgb_order(state(frames[0], "observation.environment_state"), "D")}
        )
        np.testing.assert_allclose(observation["agent_pos"], state(frames[0], "observation.state"), atol=1e-6)
        tcp, blocks = 0.0, 0.0
        for now, following in zip(frames[:-1], frames[1:], strict=True):
            obs, *_ = env.step(state(now, "action"))
            tcp = max(tcp, float(np.linalg.norm(obs["agent_pos"][:3] - state(following, "observation.state")[:3])))
            recorded = block_positions(from_rgb_order(state(following, "observation.environment_state"), "D"))
            blocks = max(blocks, float(np.linalg.norm(block_positions(env.scene_obs()) - recorded, axis=1).max()))
        figures[f"replay_{episode}_tcp_m"], figures[f"replay_{episode}_blocks_m"] = tcp, blocks
    env.close()
    return figures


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
    parser.add_argument("--oracle-pairs", type=int, help="instead: random snapshot pairs judged by both oracles")
    parser.add_argument("--record", type=Path, help="instead: record a CALVIN-layout split here (needs calvin_env)")
    parser.add_argument("--replay", type=Path, help="instead: convert a recorded split and replay it (needs lerobot)")
    args = parser.parse_args(argv)
    root = args.calvin_env.expanduser().resolve()
    if args.record:
        record_split(root, args.record, args.renderer, args.seed)
        print(f"recorded {args.record}")
        return 0
    if args.oracle_pairs:
        figures = oracle_pairs(args.oracle_pairs, args.seed)  # calvin_oracles
    elif args.replay:
        figures = replay_split(root, args.replay, args.replay.with_name(args.replay.name + "_lerobot"))
    else:
        figures = measure(root, args.renderer, args.random_steps, args.seed)
    if args.speed_steps and not (args.replay or args.oracle_pairs):
        figures.update(steps_per_second(root, args.renderer, args.speed_steps, args.seed))
    failed = [name for name, limit in tolerances(figures).items() if not figures[name] <= limit]
    for name, value in figures.items():
        limit = tolerances(figures).get(name)
        verdict = "" if limit is None else ("ok" if name not in failed else "OVER") + f" (<= {limit:g})"
        print(f"{name:28s} {value:12.6g}  {verdict}")
    if args.json:
        args.json.write_text(json.dumps({"renderer": args.renderer, "figures": figures, "failed": failed}, indent=2))
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
