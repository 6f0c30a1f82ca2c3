"""Config errors whose message reaches LeRobot's command line.

draccus, which builds `--env.*` configs for LeRobot's CLIs, replaces a ValueError or TypeError raised
while it instantiates a config by "Couldn't instantiate class X using the given arguments" and drops the
message. A `ConfigError` is neither, so draccus shows its message ("Unknown scene 'E'; valid values: ...")
as the reason the option could not be decoded. (The policy distribution has its own copy,
`lerobot_mdt.config_errors`, since it installs without gym_calvin.)
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

__all__ = ["ConfigError", "config_errors"]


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
