"""What a user sees at our command lines: help that says what it promises, output without PyBullet's
import banner, the data commands' `--help` without the simulator or torch, and a setting of the user's
that our checks refuse as one message rather than a traceback."""

from __future__ import annotations

import re
import subprocess
import sys
from itertools import takewhile
from pathlib import Path

import pytest

from gym_calvin.data.synthetic import write_synthetic_play_dataset
from lerobot_mdt.presets import PRESETS

BIN = Path(sys.executable).parent
BANNER = "pybullet build time"


def run(command: list[str], cwd: Path | None = None) -> subprocess.CompletedProcess:
    return subprocess.run(command, cwd=cwd, capture_output=True, text=True, timeout=600)


def option_help(help_text: str, option: str) -> str:
    """The lines argparse writes for `option` in `--help`, joined."""
    lines = help_text.splitlines()
    start = next(i for i, line in enumerate(lines) if line.lstrip().startswith(f"{option} "))
    rest = takewhile(lambda line: not line.lstrip().startswith("-"), lines[start + 1 :])
    return " ".join([lines[start], *rest])


@pytest.mark.slow
def test_lerobot_train_help_lists_the_presets_on_the_preset_line():
    out = run([str(BIN / "lerobot-train"), "--policy.type=mdt", "--help"])
    assert out.returncode == 0, out.stderr[-2000:]
    preset_help = option_help(out.stdout, "--policy.preset")
    missing = [name for name in PRESETS if not re.search(rf"\b{name}\b", preset_help)]
    assert not missing, preset_help


def imported_modules(importtime_log: str) -> set[str]:
    """The modules `python -X importtime` reports (the name ends each line)."""
    return {line.rsplit("|", 1)[1].strip() for line in importtime_log.splitlines() if line.startswith("import time:")}


@pytest.mark.parametrize("module", ["gym_calvin.data", "gym_calvin.data.hub_layouts", "gym_calvin.data.labelled"])
def test_the_data_commands_help_loads_neither_the_simulator_nor_torch(module):
    out = run([sys.executable, "-X", "importtime", "-m", module, "--help"])
    assert out.returncode == 0 and out.stdout.startswith("usage:"), out.stderr[-2000:]
    assert BANNER not in out.stdout + out.stderr
    heavy = imported_modules(out.stderr) & {"pybullet", "torch", "lerobot", "datasets", "pandas"}
    assert not heavy, f"`python -m {module} --help` imports {sorted(heavy)}"


def test_an_env_reset_prints_no_pybullet_banner(capfd):
    """pybullet prints its banner from C when first imported; gym_calvin imports it quietly. Fresh
    processes, so that pybullet is not already imported; capfd holds what they write to fds 1 and 2."""
    subprocess.run([sys.executable, "-c", "import pybullet"], check=True, timeout=120)
    assert BANNER in "".join(capfd.readouterr()), "this pybullet prints no banner: the test below shows nothing"
    reset = "from gym_calvin.env import CalvinEnv; env = CalvinEnv(obs_type='state'); env.reset(seed=0); env.close()"
    subprocess.run([sys.executable, "-c", reset], check=True, timeout=300)
    out, err = capfd.readouterr()
    assert BANNER not in out + err and out == "", out + err


def test_hub_layouts_on_a_folder_that_is_no_split_names_that_folder(tmp_path):
    folder = tmp_path / "not_a_split"
    folder.mkdir()
    command = [sys.executable, "-m", "gym_calvin.data.hub_layouts", "--layout", "traly", "--input", str(folder)]
    out = run([*command, "--output-root", str(tmp_path / "out"), "--repo-id", "you/calvin"])
    assert out.returncode != 0
    assert f"is {folder} a CALVIN split directory?" in out.stderr, out.stderr


@pytest.mark.slow
def test_mdt_train_refuses_an_action_key_the_dataset_lacks_in_one_message(tmp_path):
    dataset = write_synthetic_play_dataset(tmp_path / "play", num_episodes=2, frames_per_episode=20, cameras=False)
    out = run(
        [
            sys.executable,
            "-m",
            "lerobot_mdt.train",
            "--policy.type=mdt",
            "--policy.preset=cpu",
            "--policy.device=cpu",
            "--policy.action_key=actions",
            "--dataset.repo_id=local/synthetic_play",
            f"--dataset.root={dataset}",
            "--steps=1",
            "--batch_size=2",
            "--num_workers=0",
            "--trackio.enable=false",
            f"--output_dir={tmp_path / 'train'}",
        ],
        cwd=tmp_path,
    )
    assert out.returncode != 0
    assert "Traceback" not in out.stdout + out.stderr, out.stderr[-3000:]
    last = out.stderr.strip().splitlines()[-1]
    assert last.startswith("error: --policy.action_key='actions' is not a feature of the dataset: ["), last


def test_the_jobs_without_gym_calvin_say_what_calvin_envs_own_python_needs_instead():
    """The parity recordings run in calvin_env's Python, which must not get LeRobot and torch: the error
    of a Python without gym_calvin says how to run there too."""
    code = "import sys; sys.modules['gym_calvin'] = None; import mdt_jobs"
    out = run([sys.executable, "-c", code])
    assert out.returncode != 0
    message = out.stderr.strip().splitlines()[-1]
    assert "pip install 'lerobot_policy_mdt[calvin]'" in message
    assert "PYTHONPATH=." in message and "pip install gymnasium tqdm" in message, message


def test_the_parity_recorder_needs_no_lerobot_or_torch():
    """What `scripts/calvin_parity.py --record` imports: nothing of LeRobot's or torch's."""
    code = "import sys, mdt_jobs.calvin_parity; print(' '.join(sorted(sys.modules)))"
    out = run([sys.executable, "-c", code])
    assert out.returncode == 0, out.stderr[-2000:]
    loaded = {name.split(".")[0] for name in out.stdout.split()}
    assert not loaded & {"lerobot", "torch", "lerobot_mdt"}, sorted(loaded & {"lerobot", "torch", "lerobot_mdt"})
