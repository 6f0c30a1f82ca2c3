"""A job stage's settings beside its output, so that a resumed job reuses only what the same settings made.

Each stage of the jobs (play data, training, each evaluation, the peer row's labelled data and text
tower) makes one folder and records, in `<folder>.settings.json` beside it, the settings that
determine what the folder holds. Beside, not inside: lerobot-train and LeRobotDataset refuse a folder
that exists. The record is written before the stage runs and marked complete after it, so `run_once`
finds one of:

- no folder: the stage runs;
- a complete record of the same settings: the stage is done and skipped;
- a record of other settings: an error naming each difference, old -> new;
- an incomplete record of the same settings (the stage was interrupted): the folder is made anew;
- no record (an older version of the jobs made the folder, with settings unknown): an error.

Settings that do not change the output (threads, workers, progress bars, log paths) stay out of the
records, so changing them resumes.
"""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Callable
from pathlib import Path

SUFFIX = ".settings.json"
NOT_SET = "(not set)"
# LeRobot's command-line flags that say where things are, how often to log, or how the data is loaded, not
# what a run makes: the dataset and checkpoint are compared by what made them (`input_settings`), the
# loader's workers by the trainer.
LOCATION_FLAGS = frozenset(
    {
        "--output_dir",
        "--dataset.root",
        "--dataset.repo_id",
        "--policy.path",
        "--log_freq",
        "--env_eval_freq",
        "--num_workers",
        "--trackio.enable",
    }
)


def settings_file(output: Path) -> Path:
    """Where the settings of the stage that makes `output` are recorded: beside it."""
    return output.with_name(output.name + SUFFIX)


def _normalised(settings: dict) -> dict:
    """`settings` as JSON reads them back (tuples as lists, paths as strings), for comparing with a record."""
    return json.loads(json.dumps(settings, default=str))


def _flat(settings: dict, prefix: str = "") -> dict:
    """Nested settings as one level, the keys joined by dots (`dataset.seed`)."""
    flat = {}
    for key, value in settings.items():
        if isinstance(value, dict):
            flat.update(_flat(value, f"{prefix}{key}."))
        else:
            flat[f"{prefix}{key}"] = value
    return flat


def _shown(value) -> str:
    return value if isinstance(value, str) else json.dumps(value)


def differences(old: dict, new: dict) -> list[str]:
    """`name: old -> new` for each setting that differs between two records' settings."""
    old, new = _flat(_normalised(old)), _flat(_normalised(new))
    return [
        f"{key}: {_shown(old.get(key, NOT_SET))} -> {_shown(new.get(key, NOT_SET))}"
        for key in sorted(old.keys() | new.keys())
        if old.get(key, NOT_SET) != new.get(key, NOT_SET)
    ]


def _write(path: Path, settings: dict, complete: bool) -> None:
    staging = path.with_name(f".{path.name}.partial")
    staging.write_text(json.dumps({"complete": complete, "settings": settings}, indent=1, default=str) + "\n")
    os.replace(staging, path)  # a record is never half written


def recorded(output: Path) -> dict | None:
    """The settings a finished stage made `output` with; None where no complete record is beside it."""
    path = settings_file(output)
    if not (output.exists() and path.is_file()):
        return None
    record = json.loads(path.read_text())
    return record["settings"] if record["complete"] else None


def input_settings(path: Path) -> dict:
    """What a stage's input is: the settings of the stage that made it, or its path where no stage of
    the jobs did (a dataset given on the command line)."""
    return recorded(path) or {"root": str(path.absolute())}


def command_settings(command: list[str]) -> dict[str, str]:
    """A LeRobot command's `--flag=value` arguments as settings (`flag: value`), less `LOCATION_FLAGS`."""
    settings = {}
    for arg in command:
        flag, sep, value = arg.partition("=")
        if arg.startswith("--") and sep and flag not in LOCATION_FLAGS:
            settings[flag.removeprefix("--")] = value
    return settings


def run_once(output: Path, settings: dict, make: Callable[[], object]) -> None:
    """Make `output` with `make()` unless a finished run with the same `settings` made it (module doc)."""
    path = settings_file(output)
    settings = _normalised(settings)
    if output.exists():
        if not path.is_file():
            raise SystemExit(
                f"{output} has no {path.name} beside it: an older version of the job made it, with settings "
                "this one cannot check. Delete it to make it anew, or run with another --output-dir."
            )
        record = json.loads(path.read_text())
        changed = differences(record["settings"], settings)
        if changed:
            raise SystemExit(
                f"{output} was made with other settings than this run's (old -> new):\n  "
                + "\n  ".join(changed)
                + f"\nRun with another --output-dir, or delete {output} to make it anew with these settings."
            )
        if record["complete"]:
            return
        # An interrupted run with these settings: start over.
        if output.is_dir():
            shutil.rmtree(output)
        else:
            output.unlink()
    _write(path, settings, complete=False)
    make()
    _write(path, settings, complete=True)
