"""Entry point that LeRobot's plugin discovery imports (it matches the distribution name).

Importing it registers the `mdt` policy (config, policy class, processor steps) and, when the optional
`lerobot_env_calvin` distribution is installed (`lerobot_policy_mdt[calvin]`), the `calvin` env type with
its gym ids. MDT trains on any LeRobot dataset without it.
"""

import lerobot_mdt  # noqa: F401  registers policy type "mdt" and its processor steps

try:
    import lerobot_env_calvin  # noqa: F401  registers env type "calvin" (and, through gym_calvin, the gym ids)
except ModuleNotFoundError as error:
    if error.name != "lerobot_env_calvin":  # installed but broken (e.g. without PyBullet): say so
        raise
