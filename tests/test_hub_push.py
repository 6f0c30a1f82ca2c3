"""A training run pushed to a hub, offline up to the upload: what `--policy.push_to_hub=true` sends is a
policy that loads and acts."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from lerobot.policies.factory import make_pre_post_processors
from policy_helpers import tiny_policy_args

from gym_calvin.data.synthetic import write_synthetic_play_dataset
from lerobot_mdt import MDTPolicy

HERE = Path(__file__).parent


@pytest.mark.slow
def test_a_trained_mdt_is_pushed_whole_and_loads_from_what_was_sent(tmp_path):
    dataset = write_synthetic_play_dataset(tmp_path / "play", num_episodes=3, frames_per_episode=30)
    uploads = tmp_path / "uploads"
    args = [
        *tiny_policy_args("cpu"),
        "--policy.push_to_hub=true",
        "--policy.repo_id=you/mdt_tiny",
        "--dataset.repo_id=local/synthetic_play",
        f"--dataset.root={dataset}",
        "--steps=2",
        "--batch_size=4",
        "--num_workers=0",
        "--trackio.enable=false",
        f"--output_dir={tmp_path / 'train'}",
    ]
    run = subprocess.run(
        [sys.executable, str(HERE / "offline_hub_train.py"), str(uploads), *args],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert run.returncode == 0, run.stderr[-4000:]
    assert "Model pushed to https://huggingface.co/you/mdt_tiny" in run.stderr
    # The repository as the hub holds it after the pushes' commits, in order, onto its main branch.
    repo = tmp_path / "repo"
    commits = sorted((p for p in uploads.iterdir() if p.is_dir()), key=lambda p: int(p.name))
    assert {p.with_suffix(".revision").read_text() for p in commits} == {"None"}, "all to the main branch"
    for commit in commits:
        shutil.copytree(commit, repo, dirs_exist_ok=True)
    sent = {path.name for path in repo.iterdir()}
    for name in ("model.safetensors", "config.json", "policy_preprocessor.json", "policy_postprocessor.json"):
        assert name in sent, sorted(sent)
    assert "README.md" in sent and "train_config.json" in sent  # the model card and how it was trained
    assert json.loads((repo / "config.json").read_text())["type"] == "mdt"
    # The pushed files are a policy: it loads with its processors and acts, as lerobot-eval would from the hub.
    folder = repo
    policy = MDTPolicy.from_pretrained(folder)
    policy.eval()
    pre, post = make_pre_post_processors(policy.config, pretrained_path=str(folder))
    observation = {
        "observation.state": torch.zeros(1, 15),
        "observation.environment_state": torch.zeros(1, 24),
        "task": ["open the drawer"],
    }
    with torch.inference_mode():
        action = post(policy.select_action(pre(observation)))
    assert action.shape == (1, 7) and torch.isfinite(action).all()
