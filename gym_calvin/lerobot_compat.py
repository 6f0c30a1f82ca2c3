"""The private LeRobot helpers gym_calvin's env config uses, in one place, and config errors that reach the CLI.

`_LazyAsyncVectorEnv` and `freeze_after_episode_end` are private helpers of `lerobot.envs.utils`
(LeRobot 0.6) that its own multi-task envs use; `tests/test_lerobot_compat.py` fails loudly when
LeRobot renames or reshapes them. LeRobot's public API (datasets, configs, constants) is imported
where it is used.

draccus, which builds `--policy.*` and `--env.*` configs for LeRobot's CLIs, replaces a ValueError or
TypeError raised while it instantiates a config by "Couldn't instantiate class X using the given
arguments" and drops the message. A `ConfigError` is neither, so draccus shows its message ("Unknown
MDT preset 'paper-d'; valid presets: ...") as the reason the option could not be decoded.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

from lerobot.envs.utils import _LazyAsyncVectorEnv, freeze_after_episode_end

__all__ = ["ConfigError", "LazyAsyncVectorEnv", "config_errors", "freeze_after_episode_end"]

LazyAsyncVectorEnv = _LazyAsyncVectorEnv  # an AsyncVectorEnv whose workers start when first used


class ConfigError(Exception):
    """A config dataclass was given an invalid setting; the message names it and the valid values."""


@contextmanager
def config_errors(config_name: str) -> Iterator[None]:
    """Re-raise a ValueError or TypeError of a config's checks as a `ConfigError` naming the config."""
    try:
        yield
    except (ValueError, TypeError) as error:
        message = str(error) if config_name in str(error) else f"{config_name}: {error}"
        raise ConfigError(message) from error
