"""Goal images for image-goal evaluation: the static camera's view of a state in which a task is done.

The scripted play agent performs the tasks in a second `CalvinEnv` (its own PyBullet client), so
the evaluated env's simulation is never touched. A goal image is rendered at the first step at
which the task's oracle fires, the frame that ends a language window in play data.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from gym_calvin.env import CalvinEnv
from gym_calvin.play_agent import PlayAgent, perform, settle
from gym_calvin.tasks import TASK_NAMES

GOAL_ATTEMPTS = 3  # agent runs (fresh random motions) before a goal counts as not reached


class GoalRenderer:
    """Renders goal images with the play agent in a separate, state-only env of the same scene."""

    def __init__(self, scene: str, renderer: str):
        # The task only names the env; the agent's tasks are checked with their own oracles.
        self._env = CalvinEnv(scene=scene, task=TASK_NAMES[0], obs_type="state", renderer=renderer, render_mode=None)

    def render(
        self, tasks: Sequence[str], scene_obs: np.ndarray, robot_obs: np.ndarray, rng: np.random.Generator
    ) -> tuple[list[np.ndarray], list[bool]]:
        """One goal image per task, the tasks performed one after another from (scene_obs, robot_obs).

        Returns the images and whether each task was done. A task the agent does not finish is
        retried from the state it started in, up to `GOAL_ATTEMPTS` runs; then its image shows the
        state the last run reached, and the next task starts from the failed task's start state.
        """
        if not tasks:
            raise ValueError("render needs at least one task")
        agent = self._restore(scene_obs, robot_obs, rng)
        images, reached = [], []
        for task in tasks:
            start = (self._env.scene_obs(), self._env.robot_obs())
            for attempt in range(GOAL_ATTEMPTS):
                if attempt:
                    agent = self._restore(*start, rng)
                image, done = self._perform(agent, task)
                if done:
                    break
            else:
                agent = self._restore(*start, rng)  # the next task starts from where this one did
            images.append(image)
            reached.append(done)
        return images, reached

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
