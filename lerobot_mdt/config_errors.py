"""Config errors whose message reaches LeRobot's command line.

draccus builds `--policy.*` configs for `lerobot-train` and `lerobot-eval`; when a config's checks raise
a ValueError or TypeError while it is instantiated, draccus reports only "Couldn't instantiate class"
and loses the reason. `config_errors` turns those two into a `ConfigError`, an exception draccus passes
through with its message (e.g. the unknown preset and the valid ones). A setting refused later, when
the trainer reads the dataset (`dataset_keys`), is a `ConfigError` too, and `python -m lerobot_mdt.train`
prints a `ConfigError`'s message alone (`error: ...`) rather than a traceback.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

__all__ = ["ConfigError", "config_errors"]


class ConfigError(Exception):
    """An invalid setting of a config; the message names the setting and what it accepts."""


@contextmanager
def config_errors(config_name: str) -> Iterator[None]:
    """Re-raise a ValueError or TypeError inside the block as a `ConfigError` that names `config_name` once."""
    try:
        yield
    except (ValueError, TypeError) as error:
        message = str(error)
        if config_name not in message:
            message = f"{config_name}: {message}"
        raise ConfigError(message) from error
