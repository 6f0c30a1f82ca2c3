"""The CALVIN tabletop (Mees et al. 2022) as a Gymnasium env, built from our own procedural assets
or, with `calvin_env_path`, from CALVIN's own in a user's calvin_env checkout.

Layers, each importing only the ones above it in this list:
- `gym_calvin.sim`: the simulator (assets with every per-scene fact, robot, scene, the desk's
  geometry the play agent plans with, the scene-state snapshot the oracles read);
- `gym_calvin.protocol`: CALVIN's benchmark protocol (task oracles, symbolic chains and start
  states, language, results tables), free of PyBullet;
- `gym_calvin.episodes` and `gym_calvin.env`: the episode kinds (a chain, a task, free play) and
  `CalvinEnv`, one task or CALVIN's 5-task chains with language goals;
- `gym_calvin.play`: the scripted play agent; `gym_calvin.data`: play datasets (schema, writer,
  generation, conversion of the real CALVIN data, synthetic data for tests);
- `gym_calvin.goal_images` and `gym_calvin.env_config`: goal images as a wrapper, and LeRobot's
  `calvin` env type.

The harness that measures and runs jobs on it (benchmarks, the main job, evaluations) is not part of
the package: it is `mdt_jobs`, in the repository's scripts/.

Importing the package registers the gym ids `gym_calvin/long_horizon-v0` and `gym_calvin/<task>-v0`
for each of CALVIN's 34 tasks (`gym.make(id, goal_type="image")` adds goal images; Gymnasium makes
the latest version for an unversioned id, `gym_calvin/<task>`, with a warning) and imports nothing heavier than the
protocol; importing `gym_calvin.env_config` registers LeRobot's `calvin` env type
(`lerobot_env_calvin`, the module LeRobot's plugin discovery imports, does).
"""

import gymnasium as gym

from gym_calvin.protocol.chains import LONG_HORIZON, chain_index, get_sequences, max_episode_steps
from gym_calvin.protocol.task_specs import TASK_NAMES

__all__ = ["ENV_VERSION", "LONG_HORIZON", "TASK_NAMES", "chain_index", "get_sequences", "gym_id", "max_episode_steps"]

ENV_VERSION = 0  # the ids' -vN: grows when a change alters what an episode of the same id does


def gym_id(task: str) -> str:
    """The versioned gym id of `task` (long_horizon or one of TASK_NAMES)."""
    return f"gym_calvin/{task}-v{ENV_VERSION}"


for _task in (LONG_HORIZON, *TASK_NAMES):
    if gym_id(_task) not in gym.registry:
        gym.register(
            id=gym_id(_task),
            entry_point="gym_calvin.goal_images:make_calvin_env",
            max_episode_steps=max_episode_steps(_task),
            kwargs={"task": _task},
        )
