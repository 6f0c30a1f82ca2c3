"""A job's settings as a frozen dataclass, and the argparse command line that fills it.

Each field declared with `option` becomes a flag: `--field-name`, its type read off the default (or
`value_type`), a `bool` a switch, a tuple a repeatable flag (`repeat=True`) or a list of values. A job
checks its settings in `__post_init__` and raises `ValueError`; the command line shows that as
argparse's usage error.
"""

from __future__ import annotations

import argparse
import dataclasses
from collections.abc import Sequence
from typing import Any


def option(
    default: Any,
    help: str = "",
    *,
    choices: Sequence | None = None,
    value_type: type | None = None,
    repeat: bool = False,
    metavar: str | None = None,
) -> Any:
    """A job setting: its default and how its flag reads (`value_type` where the default is None or a
    tuple; `repeat`: one flag per value instead of a list after one flag)."""
    metadata = {"help": help, "choices": choices, "type": value_type, "repeat": repeat, "metavar": metavar}
    return dataclasses.field(default=default, metadata=metadata)


def build_parser(job_class: type, description: str | None) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=description, formatter_class=argparse.RawDescriptionHelpFormatter)
    for field in dataclasses.fields(job_class):
        meta, default = field.metadata, field.default
        flag = "--" + field.name.replace("_", "-")
        shown = "" if default is None or default == () or isinstance(default, bool) else f"default: {default}"
        text = "; ".join(part for part in (meta.get("help", "").replace("%", "%%"), shown) if part)
        common = {"help": text or None, "dest": field.name}
        if isinstance(default, bool):
            parser.add_argument(flag, action="store_true", **common)
        elif isinstance(default, tuple):
            kind = meta.get("type") or str
            if meta.get("repeat"):
                parser.add_argument(flag, action="append", type=kind, metavar=meta.get("metavar"), **common)
            else:
                parser.add_argument(flag, nargs="+", type=kind, choices=meta.get("choices"), **common)
        else:
            kind = meta.get("type") or type(default)
            parser.add_argument(flag, type=kind, choices=meta.get("choices"), metavar=meta.get("metavar"), **common)
    parser.set_defaults(**{field.name: None for field in dataclasses.fields(job_class)})
    return parser


def parse[Job](job_class: type[Job], argv: list[str] | None = None, description: str | None = None) -> Job:
    """The job's settings from the command line `argv` (None: sys.argv); flags left out keep their
    defaults."""
    parser = build_parser(job_class, description)
    given = {name: value for name, value in vars(parser.parse_args(argv)).items() if value is not None}
    given = {name: tuple(value) if isinstance(value, list) else value for name, value in given.items()}
    try:
        return job_class(**given)
    except ValueError as error:
        parser.error(str(error))
