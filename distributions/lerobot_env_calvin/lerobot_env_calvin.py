"""Entry point that LeRobot's plugin discovery imports (it matches the distribution name).

Importing it registers the `calvin` env type (`--env.type=calvin`) and, through `gym_calvin`, the
gym ids `gym_calvin/<task>-v0`.
"""

import gym_calvin.env_config  # noqa: F401  registers env type "calvin"
