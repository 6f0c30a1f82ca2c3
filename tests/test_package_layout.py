"""The runtime packages hold no harness: importing every module of gym_calvin and lerobot_mdt pulls in
neither matplotlib nor the job package, and the job package's command lines are thin."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

SCRIPTS = Path(__file__).resolve().parents[1] / "scripts"
IMPORT_EVERY_MODULE = """
import importlib, pkgutil, sys
import gym_calvin, lerobot_mdt
for package in (gym_calvin, lerobot_mdt):
    for module in pkgutil.walk_packages(package.__path__, package.__name__ + "."):
        if not module.name.endswith("__main__"):
            importlib.import_module(module.name)
print(sorted(name for name in sys.modules if name.split(".")[0] in ("matplotlib", "mdt_jobs")))
"""


def test_the_runtime_packages_import_no_plotting_and_no_jobs():
    done = subprocess.run([sys.executable, "-c", IMPORT_EVERY_MODULE], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.strip().splitlines()[-1] == "[]"


def test_scripts_are_command_lines_that_import_no_other_script():
    names = {path.stem for path in SCRIPTS.glob("*.py")}
    for path in SCRIPTS.glob("*.py"):
        text = path.read_text()
        assert len(text.splitlines()) <= 50, path.name
        imported = {
            line.split()[1].split(".")[0] for line in text.splitlines() if line.startswith(("import ", "from "))
        }
        assert not imported & names, f"{path.name} imports another script: {imported & names}"
