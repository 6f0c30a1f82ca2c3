"""The unchanged `lerobot-train` trains MDT on a play dataset, checkpoints, and resumes."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from policy_helpers import tiny_policy_args

from gym_calvin.data.synthetic import write_synthetic_play_dataset

LEROBOT_TRAIN = str(Path(sys.executable).with_name("lerobot-train"))
TINY_POLICY = tiny_policy_args("cpu_image")


def run(args: list[str], cwd: Path) -> str:
    out = subprocess.run([LEROBOT_TRAIN, *args], cwd=cwd, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-4000:]
    return out.stdout + out.stderr


@pytest.mark.slow
def test_lerobot_train_runs_checkpoints_and_resumes(tmp_path):
    dataset = write_synthetic_play_dataset(tmp_path / "play", num_episodes=4, frames_per_episode=30)
    output = tmp_path / "train"
    log = run(
        [
            *TINY_POLICY,
            "--dataset.repo_id=local/synthetic_play",
            f"--dataset.root={dataset}",
            "--steps=4",
            "--batch_size=4",
            "--save_freq=2",
            "--log_freq=1",
            "--num_workers=0",
            f"--output_dir={output}",
            "--trackio.enable=false",
            # CALVIN evaluated during training, with no flag beyond the env's own: cameras, a short episode.
            "--env.type=calvin",
            "--env.task=open_drawer",
            "--env_eval_freq=4",
            "--eval.n_episodes=1",
            "--eval.max_episode_steps=10",
        ],
        cwd=tmp_path,
    )
    for term in ("loss_image_goal", "loss_language_goal", "loss_alignment", "language_fraction"):
        assert term in log
    assert "Eval policy at step 4" in log and "'task_group': 'open_drawer'" in log, log[-3000:]
    assert list((output / "eval").rglob("*.mp4")), "the in-training evaluation wrote its video"
    checkpoint = output / "checkpoints" / "000004" / "pretrained_model"
    config = json.loads((checkpoint / "config.json").read_text())
    assert config["type"] == "mdt" and config["preset"] == "cpu_image" and config["hidden_dim"] == 32
    for name in ("model.safetensors", "policy_preprocessor.json", "policy_postprocessor.json", "train_config.json"):
        assert (checkpoint / name).exists(), name
    assert not (dataset / ".mdt_goal_cache").exists()  # ResNet goal frames are decoded on demand: no copy

    log = run(
        [
            f"--config_path={output / 'checkpoints' / 'last' / 'pretrained_model' / 'train_config.json'}",
            "--resume=true",
            "--steps=6",
        ],
        cwd=tmp_path,
    )
    # The resumed run starts at step 4: it logs steps 5 and 6 only and saves the step-6 checkpoint.
    logged = [int(step) for step in re.findall(r"\bstep:(\d+)\b", log)]
    assert logged == [5, 6], logged
    assert (output / "checkpoints" / "000006" / "pretrained_model" / "model.safetensors").exists()
    state = output / "checkpoints" / "000006" / "training_state" / "training_step.json"
    assert json.loads(state.read_text())["step"] == 6


@pytest.mark.slow
def test_two_process_training_trains_one_model_with_negatives_from_both_ranks(tmp_path):
    dataset = write_synthetic_play_dataset(tmp_path / "play", num_episodes=4, frames_per_episode=30, cameras=False)
    record = tmp_path / "record"
    record.mkdir()
    # torch's launcher starts the two processes; LeRobot's Accelerator finds them (CPU: gloo).
    command = [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--nproc_per_node=2",
        "--master_port=29411",
        str(Path(__file__).with_name("distributed_train.py")),
        str(record),
        "--policy.type=mdt",
        "--policy.preset=cpu",
        "--policy.hidden_dim=32",
        "--policy.n_heads=4",
        "--policy.n_encoder_layers=1",
        "--policy.n_decoder_layers=1",
        "--policy.device=cpu",
        "--dataset.repo_id=local/synthetic_play",
        f"--dataset.root={dataset}",
        "--steps=3",
        "--batch_size=4",
        "--num_workers=0",
        f"--output_dir={tmp_path / 'train'}",
        "--trackio.enable=false",
    ]
    out = subprocess.run(command, cwd=tmp_path, capture_output=True, text=True, timeout=900)
    assert out.returncode == 0, out.stderr[-4000:]
    weights = [torch.load(record / f"weights_rank{rank}.pt") for rank in (0, 1)]
    assert weights[0].keys() == weights[1].keys()
    for name, tensor in weights[0].items():
        torch.testing.assert_close(weights[1][name], tensor, msg=name)  # DDP: one model on both ranks
    for rank in (0, 1):
        gathers = json.loads((record / f"gathers_rank{rank}.json").read_text())
        assert gathers, "the alignment loss ran"
        # Each InfoNCE view holds this rank's rows and the other rank's: negatives from both.
        assert all(total >= local for local, total in gathers) and any(total > local for local, total in gathers)
    assert (tmp_path / "train" / "checkpoints" / "000003" / "pretrained_model" / "model.safetensors").exists()
