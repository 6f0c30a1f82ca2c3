"""Goal images for image-goal evaluation: the static camera's view of a state in which a task is done.

`GoalImages` wraps a `CalvinEnv`: the scripted play agent performs the episode's (sub)tasks one
after another in a second, state-only `CalvinEnv` (its own PyBullet client, so the evaluated
simulation is never touched), each when its subtask starts, and the wrapper adds the current
subtask's goal image to the observation as `obs["pixels"]["goal"]`, a new one when a chain's subtask
switches. A goal image is
rendered at the first step at which the task's oracle fires, the frame that ends a language window
in play data. `info["goal_reached"]` is False where the agent did not reach the goal and the image
shows where it got to. `task_description` is "" (the goal is the image).

`make_calvin_env` is what the gym ids run: `gym.make("gym_calvin/<task>-v0", goal_type="image")` gets
the wrapped env, other goal types the bare one.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from gym_calvin.env import LANGUAGE_GOAL_TYPES, CalvinEnv
from gym_calvin.episodes import FREE_PLAY
from gym_calvin.play.agent import PlayAgent, perform, settle
from gym_calvin.sim.camera import STATIC_CAMERA

GOAL_TYPES = (*LANGUAGE_GOAL_TYPES, "image")
GOAL_ATTEMPTS = 3  # agent runs (fresh random motions) before a goal counts as not reached

logger = logging.getLogger(__name__)


class GoalRenderer:
    """Renders goal images with the play agent in a separate, state-only env of the same scene: `start`
    from an episode's first state, then `next_goal` for each (sub)task in turn, each performed from
    where the one before left the scene."""

    def __init__(self, scene: str, renderer: str, calvin_env_path: str | None = None):
        # Free play: the agent's tasks are checked with their own oracles.
        self._env = CalvinEnv(
            scene=scene,
            task=FREE_PLAY,
            obs_type="state",
            renderer=renderer,
            render_mode=None,
            calvin_env_path=calvin_env_path,
        )
        self._agent: PlayAgent | None = None
        self._rng: np.random.Generator | None = None

    def start(self, scene_obs: np.ndarray, robot_obs: np.ndarray, rng: np.random.Generator) -> None:
        """Begin an episode's goals at (scene_obs, robot_obs); the agent draws its motions from `rng`."""
        self._rng = rng
        self._agent = self._restore(scene_obs, robot_obs, rng)

    def next_goal(self, task: str) -> tuple[np.ndarray, bool]:
        """The goal image of `task` and whether the agent did it. A task the agent does not finish is
        retried from the state it started in, up to `GOAL_ATTEMPTS` runs; then its image shows the
        state the last run reached, and the next task starts from the failed task's start state."""
        if self._agent is None:
            raise RuntimeError("call start() before next_goal()")
        start = (self._env.scene_obs(), self._env.robot_obs())
        for attempt in range(GOAL_ATTEMPTS):
            if attempt:
                self._agent = self._restore(*start, self._rng)
            image, done = self._perform(self._agent, task)
            if done:
                return image, True
        self._agent = self._restore(*start, self._rng)  # the next task starts from where this one did
        return image, False

    def render(
        self, tasks: Sequence[str], scene_obs: np.ndarray, robot_obs: np.ndarray, rng: np.random.Generator
    ) -> tuple[list[np.ndarray], list[bool]]:
        """Every task's goal image at once (`start`, then `next_goal` for each), and whether each was done."""
        if not tasks:
            raise ValueError("render needs at least one task")
        self.start(scene_obs, robot_obs, rng)
        goals = [self.next_goal(task) for task in tasks]
        return [image for image, _ in goals], [done for _, done in goals]

    def _restore(self, scene_obs: np.ndarray, robot_obs: np.ndarray, rng: np.random.Generator) -> PlayAgent:
        """Put the goal env in (scene_obs, robot_obs), let contacts form, and start a fresh agent."""
        self._env.reset(options={"scene_obs": scene_obs, "robot_obs": robot_obs})
        settle(self._env)
        return PlayAgent(self._env, rng)

    def _perform(self, agent: PlayAgent, task: str) -> tuple[np.ndarray, bool]:
        """Run the agent's whole motion for `task`; the image at the oracle's first firing (or the end)."""
        goals = []
        perform(self._env, agent, task, observation=None, on_done=lambda: goals.append(self._env.render_static()))
        if not goals:
            return self._env.render_static(), False
        return goals[0], True

    def close(self) -> None:
        self._env.close()


class GoalImages(gym.Wrapper):
    """A `CalvinEnv` whose goals are images of the current subtask done (see the module docstring)."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        calvin = env.unwrapped
        if not isinstance(calvin, CalvinEnv):
            raise TypeError(f"GoalImages wraps a CalvinEnv, got {type(calvin).__name__}")
        size = STATIC_CAMERA["size"]
        pixels = dict(env.observation_space.spaces.get("pixels", spaces.Dict()).spaces)
        pixels["goal"] = spaces.Box(0, 255, shape=(size, size, 3), dtype=np.uint8)
        self.observation_space = spaces.Dict({**env.observation_space.spaces, "pixels": spaces.Dict(pixels)})
        self._renderer = GoalRenderer(calvin.scene, calvin.renderer, calvin.calvin_env_path)
        self._goals: list[np.ndarray] = []
        self._reached: list[bool] = []

    @property
    def task_description(self) -> str:
        return ""

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        calvin = self.env.unwrapped
        agent_rng = np.random.default_rng(int(calvin.np_random.integers(2**63)))
        self._renderer.start(calvin.scene_obs(), calvin.robot_obs(), agent_rng)
        self._goals, self._reached = [], []
        return self._with_goal(obs, info)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        obs, info = self._with_goal(obs, info)
        return obs, reward, terminated, truncated, info

    def _with_goal(self, obs: dict, info: dict) -> tuple[dict, dict]:
        """Add the current subtask's goal, rendered when that subtask starts: a chain that fails
        early renders only the goals it reached."""
        calvin = self.env.unwrapped
        index = calvin.subtask_index()
        while len(self._goals) <= index:
            task = calvin.subtasks[len(self._goals)]
            image, reached = self._renderer.next_goal(task)
            if not reached:
                logger.warning("goal image for %s shows a state where the task is not done", task)
            self._goals.append(image)
            self._reached.append(reached)
        obs = {**obs, "pixels": {**obs.get("pixels", {}), "goal": self._goals[index].copy()}}
        return obs, {**info, "goal_reached": self._reached[index]}

    def close(self):
        self._renderer.close()
        super().close()


def make_calvin_env(goal_type: str = "language", **kwargs) -> gym.Env:
    """A `CalvinEnv` (keyword arguments as its own), wrapped in `GoalImages` for goal_type="image"."""
    if goal_type not in GOAL_TYPES:
        raise ValueError(f"Unknown goal_type {goal_type!r}; valid values: {', '.join(GOAL_TYPES)}")
    if goal_type == "image":
        return GoalImages(CalvinEnv(**kwargs))
    return CalvinEnv(goal_type=goal_type, **kwargs)
