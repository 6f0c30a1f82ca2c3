"""mdt_jobs.cli: a job's settings dataclass and the command line that fills it."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from mdt_jobs.cli import build_parser, option, parse


@dataclasses.dataclass(frozen=True)
class Job:
    output_dir: Path = option(Path("out"), "where it writes")
    steps: int = option(10, "how many")
    fast: bool = option(False, "a switch")
    mode: str = option("a", choices=("a", "b"))
    extra: tuple[str, ...] = option((), "repeatable", repeat=True, metavar="X=Y")
    rows: tuple[str, ...] = option(("r1", "r2"), choices=("r1", "r2", "r3"))
    dataset: Path | None = option(None, value_type=Path)

    def __post_init__(self):
        if self.steps < 1:
            raise ValueError("--steps must be at least 1")


def test_flags_left_out_keep_the_defaults():
    assert parse(Job, []) == Job()


def test_every_kind_of_flag_fills_its_field():
    job = parse(
        Job,
        ["--output-dir", "o", "--steps", "3", "--fast", "--mode", "b", "--extra", "p=1", "--extra", "q=2"]
        + ["--rows", "r3", "r1", "--dataset", "d"],
    )
    assert job == Job(Path("o"), 3, True, "b", ("p=1", "q=2"), ("r3", "r1"), Path("d"))


def test_a_settings_error_is_the_command_lines_usage_error(capsys):
    with pytest.raises(SystemExit):
        parse(Job, ["--steps", "0"])
    assert "--steps must be at least 1" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        parse(Job, ["--mode", "c"])


def test_help_shows_each_default():
    text = build_parser(Job, "a job").format_help()
    assert "where it writes; default: out" in text and "default: 10" in text and "repeatable" in text
