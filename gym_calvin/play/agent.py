"""A scripted play agent: performs each of CALVIN's 34 tasks from the env's true state, and
records play episodes (random applicable tasks back to back) with sparse language windows.

The agent reads block poses, joint values and the desk's geometry (`gym_calvin.sim.assets`) from the
env and plans each task as a few tool-pose waypoints (approach, contact, manipulate, retreat).
Every waypoint, speed, pause and grasp choice is drawn at random, and a slowly drifting offset is
added in free space, so that one task yields many different trajectories, as human play does.

It drives `CalvinEnv` in relative mode: at each step the planned absolute tool pose `a` becomes
CALVIN's relative action (`rel_action`), which is what the env executes and what play data
records, next to `a` itself as the absolute action. The env integrates relative actions into its
IK target, so a hand that is blocked (by a block under the fingers, a joint limit) would wind the
target ever further away until the arm folds into a pose it cannot leave; `bounded_step` keeps the
target within a few centimetres of the hand, as an operator lets go of a blocked motion.

    python -m gym_calvin.play.agent --trials 20   # per-task success rates under the oracles
"""

from __future__ import annotations

import argparse
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

import numpy as np
from tqdm import tqdm

from gym_calvin.data.dataset import (
    ABSOLUTE_ACTION,
    ACTION,
    ENVIRONMENT_STATE,
    GRIPPER_IMAGE,
    STATE,
    STATIC_IMAGE,
    LanguageWindow,
)
from gym_calvin.env import CalvinEnv
from gym_calvin.episodes import FREE_PLAY
from gym_calvin.play.motion import Hand, bounded_step, rel_action
from gym_calvin.play.plans import FAMILY_PLANS
from gym_calvin.play.scene_queries import FAMILY_FEASIBILITY
from gym_calvin.protocol.chains import STATE_VALUES, SymbolicState, initial_states, next_state
from gym_calvin.protocol.language import TRAIN_SENTENCES
from gym_calvin.protocol.scene_states import initial_scene_obs, symbolic_state
from gym_calvin.protocol.task_specs import TASK_NAMES, task_spec
from gym_calvin.protocol.tasks import is_task_done
from gym_calvin.sim import assets
from gym_calvin.sim.calvin_checkout import use_checkout_for_this_job
from gym_calvin.sim.state import BLOCK_COLORS

# Our design unless marked otherwise: distances in metres, steps at CALVIN's 30 Hz.
MAX_TASK_STEPS = 600  # a task motion that runs longer is cut off
WINDOW_LENGTH = 64  # CALVIN lang_annotations: windows of nominally 64 frames, end inclusive
# What a completed task's language window covers: "calvin", CALVIN's last 64 frames up to the
# completion; "attempt", every frame of the agent's attempt (its motion from where the previous task
# left the hand) and at least those 64 frames. The agent takes longer than CALVIN's human operators
# (up to ~140 frames), so 64-frame windows leave the start of its longer motions unlabelled.
LANGUAGE_WINDOWS = ("calvin", "attempt")


def check_language_windows(language_windows: str) -> None:
    if language_windows not in LANGUAGE_WINDOWS:
        raise ValueError(f"language_windows must be one of {LANGUAGE_WINDOWS}, got {language_windows!r}")


class PlayAgent(Hand):
    """Plans and yields absolute actions (7: tool xyz, Euler xyz, gripper) for one task at a time:
    each task's family plan (`gym_calvin.play.plans`) on the motion primitives (`Hand`) and the
    scene queries (`SceneQueries`)."""

    def __init__(self, env: CalvinEnv, rng: np.random.Generator):
        if env.action_mode != "relative":
            raise ValueError("PlayAgent drives the env with CALVIN's relative actions: use action_mode='relative'")
        super().__init__(env, rng)

    def motion(self, task: str) -> Iterator[np.ndarray]:
        """Absolute actions that perform `task` from the env's current state, then back off."""
        spec = task_spec(task)
        self.cmd = self.measured()
        self.drift = np.zeros(3)
        plan = FAMILY_PLANS[spec.family](self, **spec.args)
        yield from self.pause()
        yield from plan
        yield from self.pause()

    def feasible(self, task: str) -> bool:
        """Whether the agent can do `task` in the scene as it is (the symbolic state allows more:
        a block with another one right beside it cannot be pushed towards it, nor grasped across
        it, and a drawer half open can be moved by less than CALVIN's threshold either way)."""
        spec = task_spec(task)
        check = FAMILY_FEASIBILITY.get(spec.family)
        return True if check is None else check(self, task, **spec.args)


def settle(env: CalvinEnv) -> dict:
    """One step that holds the robot still; returns its observation. (Contacts are valid right
    after `reset`, so the play loop and `success_rates` start from the reset's observation.)"""
    hold = np.zeros(7, dtype=np.float32)
    hold[6] = env.robot_obs()[14]
    observation, *_ = env.step(hold)
    return observation


@dataclass
class TaskResult:
    done_at: int | None  # step (from the motion's first) at which the oracle first fired
    steps: int
    observation: dict  # the env's observation after the last step


def perform(
    env: CalvinEnv,
    agent: PlayAgent,
    task: str,
    observation: dict | None,
    on_step: Callable | None = None,
    on_done: Callable | None = None,
) -> TaskResult:
    """Run the agent's motion for `task` in `env` from `observation` (the env's current one).

    `on_step(observation, rel_action, absolute_action)` is called before each step with the
    observation the action was chosen in; the rel_action is exactly what the env executes.
    `on_done()` is called once, right after the step at which the task's oracle first fires.
    """
    start = env.scene_state()
    done_at = None
    steps = 0
    for absolute in agent.motion(task):
        if steps >= MAX_TASK_STEPS:
            break
        robot_obs = env.robot_obs()
        absolute = bounded_step(absolute, robot_obs, env.robot.target_pos, env.robot.target_euler)
        action = rel_action(absolute, robot_obs)
        if on_step is not None:
            on_step(observation, action, absolute)
        observation, _, terminated, truncated, _ = env.step(action.astype(np.float32))
        if done_at is None and is_task_done(task, start, env.scene_state()):
            done_at = steps
            if on_done is not None:
                on_done()
        steps += 1
        if terminated or truncated:  # a task env ends its episode at success or after CALVIN's 360 steps
            break
    return TaskResult(done_at, steps, observation)


def success_rates(tasks=TASK_NAMES, trials: int = 20, scene: str = "D", seed: int = 0) -> dict[str, float]:
    """Each task's success rate under its oracle from `trials` random start states in which it
    applies (`task_start_states.sample_task_initial_state`, drawn by the env's reset)."""
    rates = {}
    for t, task in enumerate(tqdm(tasks, desc="tasks")):
        env = CalvinEnv(scene=scene, task=task, obs_type="state")
        try:
            agent = PlayAgent(env, np.random.default_rng([seed, t]))
            successes = 0
            for trial in range(trials):
                observation, _ = env.reset(seed=seed * 100_003 + t * 1009 + trial)
                successes += perform(env, agent, task, observation).done_at is not None
            rates[task] = successes / trials
        finally:
            env.close()
    return rates


# --- play episodes ---------------------------------------------------------------------------


@dataclass
class PlayEpisode:
    """One recorded play episode: per-frame arrays (keys of the dataset's features) and a window
    for each completed task."""

    frames: dict[str, np.ndarray]
    windows: list[LanguageWindow]
    completed: list[tuple[int, str]] = field(default_factory=list)  # (frame shown done, task), inside the episode
    attempts: list[tuple[str, bool]] = field(default_factory=list)  # (task, whether its oracle fired), in order

    @property
    def num_frames(self) -> int:
        return len(self.frames[ACTION])


def applicable_tasks(symbolic: SymbolicState) -> list[str]:
    """Tasks CALVIN's state machine allows in `symbolic` (none where a block is off the map)."""
    if any(symbolic[key] not in allowed for key, allowed in STATE_VALUES.items()):
        return []
    return [task for task in TASK_NAMES if next_state(symbolic, task) is not None]


def play_tasks(symbolic: SymbolicState) -> list[str]:
    """The applicable tasks the play loop chooses from: all but those after which no task would be
    left (lifting the last free block while the drawer is closed and the open cabinet side is
    taken, for instance: CALVIN has no task that puts a held block back on the table)."""
    return [task for task in _open_tasks(symbolic) if _open_tasks(next_state(symbolic, task))]


def _open_tasks(symbolic: SymbolicState) -> list[str]:
    """The applicable tasks but placing a block in the cabinet's open side when a block already
    sits there (CALVIN's initial states never have two blocks on one side, and the hand cannot
    fit between two of them to lift either one again)."""
    tasks = applicable_tasks(symbolic)
    side = f"slider_{symbolic['slider']}"
    if any(symbolic[f"{color}_block"] == side for color in BLOCK_COLORS):
        tasks = [task for task in tasks if task != "place_in_slider"]
    return tasks


def play_episode(
    scene: str,
    length: int,
    seed,
    cameras: bool,
    task_weights: dict[str, float] | None = None,
    language_windows: str = "calvin",
) -> PlayEpisode:
    """Record one play episode of at most `length` frames: the task attempts that fit whole (fewer
    if no task applies any more), or the first `length` frames if not even one fits. Each next task
    is drawn among those the agent can do, uniformly or in proportion to `task_weights` (positive;
    1 for a task it leaves out). Every completed task gets a window with a random training
    paraphrase over `language_windows` (LANGUAGE_WINDOWS); which of them a dataset keeps is the
    generator's choice (scripts/generate_play_data.py)."""
    check_language_windows(language_windows)
    rng = np.random.default_rng(seed)
    env = CalvinEnv(scene=scene, task=FREE_PLAY, obs_type="pixels_agent_pos" if cameras else "state")
    try:
        starts = initial_states()
        symbolic = starts[int(rng.integers(len(starts)))]
        options = {"scene_obs": initial_scene_obs(symbolic, scene, rng)}
        observation, _ = env.reset(seed=int(rng.integers(2**31)), options=options)
        agent = PlayAgent(env, rng)
        columns: dict[str, list] = {STATE: [], ENVIRONMENT_STATE: [], ACTION: [], ABSOLUTE_ACTION: []}
        if cameras:
            columns.update({STATIC_IMAGE: [], GRIPPER_IMAGE: []})

        def record(obs: dict, rel_action: np.ndarray, absolute_action: np.ndarray) -> None:
            columns[STATE].append(obs["agent_pos"])
            columns[ENVIRONMENT_STATE].append(obs["environment_state"])
            columns[ACTION].append(rel_action.astype(np.float32))
            columns[ABSOLUTE_ACTION].append(absolute_action.astype(np.float32))
            if cameras:
                columns[STATIC_IMAGE].append(obs["pixels"]["static"])
                columns[GRIPPER_IMAGE].append(obs["pixels"]["gripper"])

        completed, attempts, ends = [], [], []  # ends: the frame after each attempt
        attempt_start: dict[int, int] = {}  # completion frame -> the first frame of its attempt
        while len(columns[ACTION]) < length:
            tasks = [task for task in play_tasks(symbolic_state(env.scene_state(), scene)) if agent.feasible(task)]
            if not tasks:
                break
            if task_weights is None:
                task = tasks[int(rng.integers(len(tasks)))]
            else:
                weights = np.array([task_weights.get(t, 1.0) for t in tasks])
                task = tasks[int(rng.choice(len(tasks), p=weights / weights.sum()))]
            first = len(columns[ACTION])
            result = perform(env, agent, task, observation, on_step=record)
            observation = result.observation
            attempts.append((task, result.done_at is not None))
            ends.append(len(columns[ACTION]))
            # The observation after the completing step is the first that shows the task done.
            if result.done_at is not None:
                completed.append((first + result.done_at + 1, task))
                attempt_start[completed[-1][0]] = first
        whole = sum(end <= length for end in ends)
        num_frames = ends[whole - 1] if whole else min(length, len(columns[ACTION]))
        attempts = attempts[:whole] if whole else attempts
        frames = {key: np.stack(values[:num_frames]) for key, values in columns.items()}
    finally:
        env.close()
    completed = [(end, task) for end, task in completed if end < num_frames]
    windows = []
    for end, task in completed:
        sentences = TRAIN_SENTENCES[task]
        sentence = sentences[int(rng.integers(len(sentences)))]
        start = max(0, end - WINDOW_LENGTH + 1)
        if language_windows == "attempt":
            start = min(start, attempt_start[end])
        windows.append(LanguageWindow(start, end, task, sentence))
    return PlayEpisode(frames, windows, completed, attempts)


def play_episode_job(job: tuple) -> PlayEpisode:
    """`play_episode(*job)`, for process pools."""
    return play_episode(*job)


def play_statistics(scene: str = "D", episodes: int = 40, length: int = 800, seed: int = 0) -> dict:
    """The agent in play rather than from fresh start states: per task, attempts and the fraction whose
    oracle fired (a task starts wherever the last one left the scene), and completions per 100 frames,
    which bound the language windows per frame."""
    tally: dict[str, list[int]] = {}
    frames = completions = 0
    for episode_seed in tqdm(range(seed, seed + episodes), desc="play episodes"):
        episode = play_episode(scene, length, episode_seed, cameras=False)
        frames += episode.num_frames
        completions += len(episode.completed)
        for task, done in episode.attempts:
            counts = tally.setdefault(task, [0, 0])
            counts[0] += 1
            counts[1] += done
    per_task = {task: {"attempts": n, "rate": k / n} for task, (n, k) in sorted(tally.items())}
    attempts = sum(row["attempts"] for row in per_task.values())
    return {
        "frames": frames,
        "completions_per_100_frames": 100 * completions / frames,
        "attempts": attempts,
        "success": sum(k for _, k in tally.values()) / attempts,
        "per_task": per_task,
    }


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description="Success rate of the scripted play agent on each CALVIN task.")
    parser.add_argument("--trials", type=int, default=20, help="random start states per task")
    parser.add_argument(
        "--play-episodes",
        type=int,
        default=0,
        help="instead: success in N state-only play episodes of 800 frames, and completions per 100 frames",
    )
    parser.add_argument("--scene", choices=assets.SCENES, default="D")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--tasks", nargs="*", default=list(TASK_NAMES), help="a subset of the 34 tasks")
    parser.add_argument("--calvin-env", help="a calvin_env checkout: act in CALVIN's own scene")
    args = parser.parse_args(argv)
    if args.calvin_env:
        use_checkout_for_this_job(args.calvin_env)
    if args.trials < 1:
        parser.error("--trials must be at least 1")
    for task in args.tasks:
        if task not in TASK_NAMES:
            parser.error(f"unknown task {task!r}; valid tasks: {', '.join(TASK_NAMES)}")
    if args.play_episodes:
        stats = play_statistics(args.scene, args.play_episodes, seed=args.seed)
        width = max(map(len, stats["per_task"]))
        for task, row in stats["per_task"].items():
            print(f"{task:<{width}}  {row['rate']:6.1%} of {row['attempts']}")
        print(
            f"{stats['attempts']} attempts, {stats['success']:.1%} succeed; {stats['frames']} frames, "
            f"{stats['completions_per_100_frames']:.2f} completions per 100 frames"
        )
        return
    rates = success_rates(args.tasks, args.trials, args.scene, args.seed)
    width = max(map(len, rates))
    for task, rate in rates.items():
        print(f"{task:<{width}}  {rate:6.1%}")
    print(f"{'mean':<{width}}  {np.mean(list(rates.values())):6.1%}")


if __name__ == "__main__":
    main()
