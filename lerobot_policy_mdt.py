"""Entry point that LeRobot's plugin discovery imports (it matches the distribution name).

Importing it registers the `mdt` policy (config, policy class, processor steps) and, through
`lerobot_env_calvin`, the `calvin` env type with its gym ids.
"""

import lerobot_env_calvin  # noqa: F401  registers env type "calvin" (and, through gym_calvin, the gym ids)
import lerobot_mdt  # noqa: F401  registers policy type "mdt" and its processor steps
