"""The CALVIN tabletop (Mees et al. 2022) as a Gymnasium env, built from our own procedural assets.

Importing the package registers the gym ids `gym_calvin/long_horizon` and `gym_calvin/<task>` for
each of CALVIN's 34 tasks, and LeRobot's `calvin` env type (`--env.task=long_horizon`,
`all_tasks` or a comma-separated task list; `--env.goal_type=language` or `image`).
"""

import gymnasium as gym

from gym_calvin.env import LONG_HORIZON, CalvinEnv, chain_index
from gym_calvin.env_config import ALL_TASKS, CalvinEnvConfig, max_episode_steps
from gym_calvin.scene import from_rgb_order, to_rgb_order
from gym_calvin.sequences import get_sequences
from gym_calvin.tasks import TASK_NAMES

__all__ = [
    "ALL_TASKS",
    "LONG_HORIZON",
    "TASK_NAMES",
    "CalvinEnv",
    "CalvinEnvConfig",
    "chain_index",
    "from_rgb_order",
    "get_sequences",
    "to_rgb_order",
]

for _task in (LONG_HORIZON, *TASK_NAMES):
    if f"gym_calvin/{_task}" not in gym.registry:
        gym.register(
            id=f"gym_calvin/{_task}",
            entry_point="gym_calvin.env:CalvinEnv",
            max_episode_steps=max_episode_steps(_task),
            kwargs={"task": _task},
        )
