"""Opt-in: gym_calvin in CALVIN's own scenes against calvin_env itself (scripts/calvin_parity.py).

Runs where $CALVIN_ENV_PATH names a calvin_env checkout and calvin_env (with hydra-core) is importable
in this Python; skipped otherwise. Every figure must be within the script's bound (BENCHMARKS.md).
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
pytestmark = pytest.mark.skipif(not CHECKOUT, reason="set CALVIN_ENV_PATH to a calvin_env checkout to run it")


@pytest.mark.parametrize("renderer", ["tiny", "egl"])
def test_states_images_and_free_motion_match_calvin_env(renderer, tmp_path):
    if importlib.util.find_spec("calvin_env") is None or importlib.util.find_spec("hydra") is None:
        pytest.skip("calvin_env and hydra-core are not importable in this Python")
    out = tmp_path / "parity.json"
    command = [sys.executable, str(SCRIPT), "--calvin-env", CHECKOUT, "--renderer", renderer, "--speed-steps", "0"]
    subprocess.run([*command, "--json", str(out)], check=False, timeout=1800)
    result = json.loads(out.read_text())
    assert result["failed"] == [], {name: result["figures"][name] for name in result["failed"]}
    assert result["figures"]["push_block_moved_m"] > 0.1  # the scripted push did move the block


def test_oracles_agree_with_calvins_tasks_on_random_snapshot_pairs(tmp_path):
    if importlib.util.find_spec("calvin_env") is None:
        pytest.skip("calvin_env is not importable in this Python")
    out = tmp_path / "oracles.json"
    command = [sys.executable, str(SCRIPT), "--calvin-env", CHECKOUT, "--oracle-pairs", "30000"]
    subprocess.run([*command, "--json", str(out)], check=False, timeout=1800)
    figures = json.loads(out.read_text())["figures"]
    assert figures["oracle_differing_pairs"] == 0, figures
    assert figures["oracle_pairs_where_calvin_fires"] > 30000  # the pairs do complete tasks
