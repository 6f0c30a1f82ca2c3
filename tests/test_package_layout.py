"""The runtime packages hold no harness: importing every module of gym_calvin and lerobot_mdt pulls in
neither matplotlib nor the job package, and the job package's command lines are thin. The policy stands
without CALVIN: lerobot_mdt and the plugin module import where the env distribution is absent, and the
policy's distribution requires neither it nor PyBullet unless asked for its calvin extra."""

from __future__ import annotations

import re
import subprocess
import sys
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SCRIPTS = ROOT / "scripts"
IMPORT_EVERY_MODULE = """
import importlib, pkgutil, sys
import gym_calvin, lerobot_mdt
for package in (gym_calvin, lerobot_mdt):
    for module in pkgutil.walk_packages(package.__path__, package.__name__ + "."):
        if not module.name.endswith("__main__"):
            importlib.import_module(module.name)
print(sorted(name for name in sys.modules if name.split(".")[0] in ("matplotlib", "mdt_jobs")))
"""
# The CALVIN distribution made absent before anything is imported: its modules raise what a missing
# module raises, so the code under test cannot tell the difference.
IMPORT_WITHOUT_CALVIN = """
import importlib, pkgutil, sys

class NotInstalled:
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in ("gym_calvin", "lerobot_env_calvin"):
            raise ModuleNotFoundError(f"No module named {name!r}", name=name)
        return None

sys.meta_path.insert(0, NotInstalled())
import lerobot_mdt
for module in pkgutil.walk_packages(lerobot_mdt.__path__, "lerobot_mdt."):
    if not module.name.endswith("__main__"):
        importlib.import_module(module.name)
import lerobot_policy_mdt
from lerobot.configs import PreTrainedConfig
assert "mdt" in PreTrainedConfig.get_known_choices(), sorted(PreTrainedConfig.get_known_choices())
assert not [name for name in sys.modules if name.split(".")[0] in ("gym_calvin", "lerobot_env_calvin")]
try:
    import mdt_jobs
except ModuleNotFoundError as error:
    print(error)
else:
    raise AssertionError("mdt_jobs imports without gym_calvin")
"""


def test_the_runtime_packages_import_no_plotting_and_no_jobs():
    done = subprocess.run([sys.executable, "-c", IMPORT_EVERY_MODULE], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.strip().splitlines()[-1] == "[]"


def test_the_policy_imports_and_registers_without_calvin():
    done = subprocess.run([sys.executable, "-c", IMPORT_WITHOUT_CALVIN], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    assert "pip install 'lerobot_policy_mdt[calvin]'" in done.stdout.strip().splitlines()[-1]


def requirement_names(requirements: list[str]) -> set[str]:
    """Normalised distribution names (PEP 503) of requirement strings, without extras or versions."""
    return {re.sub(r"[-_.]+", "_", re.match(r"[A-Za-z0-9._-]+", line).group()).lower() for line in requirements}


def test_calvin_and_pybullet_are_only_in_the_calvin_extra():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    assert not requirement_names(project["dependencies"]) & {"lerobot_env_calvin", "pybullet"}
    assert "lerobot_env_calvin" in requirement_names(project["optional-dependencies"]["calvin"])
    assert "lerobot_policy_mdt[calvin]" in project["optional-dependencies"]["test"], "the tests run CALVIN"


def test_scripts_are_command_lines_that_import_no_other_script():
    names = {path.stem for path in SCRIPTS.glob("*.py")}
    for path in SCRIPTS.glob("*.py"):
        text = path.read_text()
        assert len(text.splitlines()) <= 50, path.name
        imported = {
            line.split()[1].split(".")[0] for line in text.splitlines() if line.startswith(("import ", "from "))
        }
        assert not imported & names, f"{path.name} imports another script: {imported & names}"
