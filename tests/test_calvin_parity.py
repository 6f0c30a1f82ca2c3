"""Opt-in: gym_calvin in CALVIN's own scenes against calvin_env itself (scripts/calvin_parity.py).

Runs where $CALVIN_ENV_PATH names a calvin_env checkout and calvin_env (with hydra-core) is importable
in this Python; skipped otherwise. It checks the script's bounds (BENCHMARKS.md has the figures).
"""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

CHECKOUT = os.environ.get("CALVIN_ENV_PATH")  # read before conftest removes it from each test's environment
SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "calvin_parity.py"
MET = {
    "robot_obs": 1e-5,
    "scene_obs": 1e-5,
    "static_image": 1.0,
    "gripper_image": 1.0,
    "random_tcp_m": 1e-3,
    "random_untouched_blocks_m": 2e-4,
    "push_block_m": 3e-3,
    "lift_block_m": 3e-3,
}

pytestmark = pytest.mark.skipif(not CHECKOUT, reason="set CALVIN_ENV_PATH to a calvin_env checkout to run it")


@pytest.mark.parametrize("renderer", ["tiny", "egl"])
def test_states_images_and_free_motion_match_calvin_env(renderer, tmp_path):
    if importlib.util.find_spec("calvin_env") is None or importlib.util.find_spec("hydra") is None:
        pytest.skip("calvin_env and hydra-core are not importable in this Python")
    out = tmp_path / "parity.json"
    command = [sys.executable, str(SCRIPT), "--calvin-env", CHECKOUT, "--renderer", renderer, "--speed-steps", "0"]
    subprocess.run([*command, "--json", str(out)], check=False, timeout=1800)
    figures = json.loads(out.read_text())["figures"]
    for name, bound in MET.items():
        assert figures[name] <= bound, f"{name} = {figures[name]} > {bound}"
