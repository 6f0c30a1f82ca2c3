"""CALVIN served by `python -m gym_calvin.serve` (LeRobot's env server) to `lerobot-eval` in another process,
on the loopback, bounded in time."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

BIN = Path(sys.executable).parent
ENV_FLAGS = ["--env.task=long_horizon", "--env.obs_type=state", "--env.episode_length=12"]


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


@pytest.fixture
def calvin_server(tmp_path):
    """A CALVIN env server on a free loopback port; yields its endpoint and stops it after the test."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    log = (tmp_path / "server.log").open("w")
    command = [sys.executable, "-m", "gym_calvin.serve", *ENV_FLAGS, f"--listen={endpoint}"]
    server = subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT, cwd=tmp_path)
    try:
        deadline = time.monotonic() + 120
        while "Serving" not in (tmp_path / "server.log").read_text():
            assert server.poll() is None, (tmp_path / "server.log").read_text()[-3000:]
            assert time.monotonic() < deadline, "the server did not start in 120 s"
            time.sleep(0.5)
        yield endpoint
    finally:
        server.terminate()
        try:
            server.wait(timeout=30)
        except subprocess.TimeoutExpired:
            server.kill()
        log.close()


@pytest.mark.slow
def test_lerobot_eval_runs_a_policy_against_served_calvin_chains(calvin_server, tiny_mdt_checkpoint, tmp_path):
    out = tmp_path / "eval"
    command = [
        str(BIN / "lerobot-eval"),
        f"--policy.path={tiny_mdt_checkpoint}",
        *ENV_FLAGS,
        "--env.type=calvin",
        f"--env.server.endpoint={calvin_server}",
        "--eval.n_episodes=2",
        "--eval.batch_size=2",
        "--seed=1003",
        f"--output_dir={out}",
    ]
    run = subprocess.run(command, capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert run.returncode == 0, run.stdout[-2000:] + run.stderr[-3000:]
    info = json.loads((out / "eval_info.json").read_text())
    episodes = info["per_task"][0]["metrics"]["per_episode"]
    assert [e["seed"] for e in episodes] == [1003, 1004]
    assert [e["metrics"]["chain"] for e in episodes] == [3.0, 4.0]
    table = subprocess.run(
        [sys.executable, "-m", "gym_calvin.protocol.results", str(out / "eval_info.json")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert table.returncode == 0 and "| Chains | SR 1 |" in table.stdout, table.stderr
