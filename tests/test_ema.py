"""MDT's EMA through the real trainers: each checkpoint's average is the schedule's average of the
trained weights (docs/mdt.md, "EMA"), loading a checkpoint acts with it, and lerobot-train's own
`--ema.*` is refused beside it but, with `--policy.use_ema=false`, averages by the same schedule."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
import torch
from policy_helpers import tiny_policy_args
from safetensors.torch import load_file

from gym_calvin.data.synthetic import write_synthetic_play_dataset
from lerobot_mdt import MDTConfig, MDTPolicy
from lerobot_mdt.config_errors import ConfigError

LEROBOT_TRAIN = [str(Path(sys.executable).with_name("lerobot-train"))]
MDT_TRAIN = [sys.executable, "-m", "lerobot_mdt.train"]
STEPS = 3
# MDT's schedule, as LeRobot's warm-up EMA spells it.
LEROBOT_MDT_SCHEDULE = ["--ema.type=warmup", f"--ema.power={2 / 3}", "--ema.inv_gamma=1", "--ema.max_decay=0.9999"]


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("ema") / "play"
    return write_synthetic_play_dataset(root, num_episodes=4, frames_per_episode=30, cameras=False)


def train(entry: list[str], dataset: Path, output: Path, *extra: str) -> subprocess.CompletedProcess:
    """A tiny state-only MDT trained STEPS updates, with a checkpoint after each."""
    args = [
        *tiny_policy_args("cpu"),
        "--dataset.repo_id=local/synthetic_play",
        f"--dataset.root={dataset}",
        f"--steps={STEPS}",
        "--batch_size=4",
        "--save_freq=1",
        "--log_freq=1",
        "--num_workers=0",
        f"--output_dir={output}",
        "--trackio.enable=false",
        # Steps of about 1e-2 per weight, so that a decay a few percent off shows beyond assert_close's 1e-5.
        "--policy.optimizer_lr=0.01",
        *extra,
    ]
    return subprocess.run([*entry, *args], capture_output=True, text=True, timeout=600)


def checkpoints(output: Path, folder: str) -> list[dict[str, torch.Tensor]]:
    """The saved weights of `folder` (pretrained_model or pretrained_model_ema) after updates 1..STEPS."""
    return [load_file(output / "checkpoints" / f"{n:06d}" / folder / "model.safetensors") for n in range(1, STEPS + 1)]


def mdt_decay(n: int) -> float:
    """The decay of the n-th update (n >= 1): 1 - n^(-2/3), capped at 0.9999; the first copies the weights."""
    return min(1.0 - n ** (-2.0 / 3.0), 0.9999)


def assert_averaged_by_mdts_schedule(live: list[dict], averaged: list[dict]) -> None:
    """averaged[n - 1] = decay(n) * averaged[n - 2] + (1 - decay(n)) * live[n - 1], key by key."""
    assert live[0].keys() == averaged[0].keys() and live[0]
    assert max((live[1][name] - live[0][name]).abs().max() for name in live[0]) > 1e-3  # the weights moved
    expected = live[0]
    for n in range(1, STEPS + 1):
        d = mdt_decay(n)
        expected = {name: d * expected[name] + (1 - d) * live[n - 1][name] for name in expected}
        for name, value in expected.items():
            torch.testing.assert_close(averaged[n - 1][name], value, msg=f"update {n}: {name}")
    # The average lags the trained weights (the check above is not of two copies).
    assert any(not torch.equal(averaged[-1][name], live[-1][name]) for name in expected)


def split(weights: dict[str, torch.Tensor], prefix: str) -> dict[str, torch.Tensor]:
    return {name.removeprefix(prefix): value for name, value in weights.items() if name.startswith(prefix)}


@pytest.mark.slow
def test_mdt_train_saves_mdts_average_which_a_loaded_checkpoint_acts_with(dataset, tmp_path):
    output = tmp_path / "train"
    out = train(MDT_TRAIN, dataset, output)
    assert out.returncode == 0, out.stderr[-4000:]
    saved = checkpoints(output, "pretrained_model")
    assert_averaged_by_mdts_schedule([split(w, "model.") for w in saved], [split(w, "ema_model.") for w in saved])
    assert all(int(w["ema_updates"]) == n for n, w in enumerate(saved, 1))
    assert not (output / "checkpoints" / f"{STEPS:06d}" / "pretrained_model_ema").exists()  # no second average

    # What lerobot-eval and a pushed model load: the checkpoint, in eval mode, acting with the average.
    policy = MDTPolicy.from_pretrained(output / "checkpoints" / "last" / "pretrained_model")
    assert not policy.training and policy.acting_model() is policy.ema_model
    for name, value in policy.ema_model.state_dict().items():
        torch.testing.assert_close(value, saved[-1][f"ema_model.{name}"], rtol=0, atol=0, msg=name)


@pytest.mark.slow
def test_lerobot_trains_ema_flags_are_refused_beside_mdts_own(dataset, tmp_path):
    out = train(LEROBOT_TRAIN, dataset, tmp_path / "train", "--ema.type=constant")
    assert out.returncode != 0
    assert "--ema.type=constant turns on lerobot-train's EMA" in out.stderr
    assert "--policy.use_ema=false" in out.stderr


@pytest.mark.slow
def test_with_use_ema_false_lerobot_trains_ema_averages_by_mdts_schedule(dataset, tmp_path):
    output = tmp_path / "train"
    out = train(LEROBOT_TRAIN, dataset, output, "--policy.use_ema=false", *LEROBOT_MDT_SCHEDULE)
    assert out.returncode == 0, out.stderr[-4000:]
    live, averaged = checkpoints(output, "pretrained_model"), checkpoints(output, "pretrained_model_ema")
    assert not any(name.startswith("ema_model.") for name in live[0])
    # LeRobot averages the trainable parameters, all of them MDTModel's; the rest is saved as it is.
    trained = [split(w, "model.") for w in live]
    assert_averaged_by_mdts_schedule(trained, [split(w, "model.") for w in averaged])
    for name, value in live[-1].items():
        if not name.startswith("model."):
            torch.testing.assert_close(averaged[-1][name], value, rtol=0, atol=0, msg=name)


def test_a_power_that_would_not_raise_the_decay_is_refused_at_config_time():
    with pytest.raises(ConfigError, match=r"ema_power \(0.0\) must be > 0"):
        MDTConfig(preset="cpu", ema_power=0.0)
