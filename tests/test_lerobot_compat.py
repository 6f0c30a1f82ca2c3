"""The LeRobot internals the project leans on still have the shape it uses, and config errors reach
the terminal through LeRobot's real CLIs."""

from __future__ import annotations

import inspect
import subprocess
import sys
from pathlib import Path

import pytest

from gym_calvin.config_errors import ConfigError, config_errors

BIN = Path(sys.executable).parent


def test_lerobot_internals_keep_the_signatures_we_call():
    # gym_calvin.lerobot_sim enters itself in sys.modules as the integration LeRobot imports by name.
    from lerobot.sim.config import SimConfig
    from lerobot.sim.local_vector_env import LocalVectorEnv

    for function in (LocalVectorEnv.__init__, SimConfig.resolve):
        assert 'import_module(f"lerobot.sim.integrations.{' in inspect.getsource(function)
    from lerobot.scripts import lerobot_train  # lerobot_mdt.train.run_lerobot_train wraps this function

    assert list(inspect.signature(lerobot_train.make_train_eval_datasets).parameters) == ["cfg"]
    # train() makes the training dataset and its held-out split through the module's name, which MDT replaces.
    assert "dataset, eval_dataset = make_train_eval_datasets(cfg)" in inspect.getsource(lerobot_train.train)
    assert callable(lerobot_train.main)
    # lerobot_mdt.dataset_keys gives renamed keys their offsets on a built dataset's reader.
    from lerobot.datasets.dataset_reader import DatasetReader

    assert "delta_timestamps" in inspect.signature(DatasetReader.__init__).parameters
    assert "self.delta_indices = get_delta_indices(" in inspect.getsource(DatasetReader.__init__)
    assert "self.delta_indices.items()" in inspect.getsource(DatasetReader._get_query_indices)


def test_config_errors_name_the_config_once():
    with pytest.raises(ConfigError, match=r"^CalvinEnvConfig: bad scene$"):
        with config_errors("CalvinEnvConfig"):
            raise ValueError("bad scene")
    with pytest.raises(ConfigError, match=r"^MDTConfig.x is wrong$"):
        with config_errors("MDTConfig"):
            raise TypeError("MDTConfig.x is wrong")
    assert not issubclass(ConfigError, (ValueError, TypeError)), "draccus would swallow its message"


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--policy.type=mdt", "--policy.preset=paper-d"], "Unknown MDT preset 'paper-d'; valid presets: "),
        (["--policy.type=mdt", "--policy.vision_encoder=vit"], "vision_encoder='vit' is not one of"),
        (["--policy.type=act", "--env.type=calvin", "--env.scene=E"], "Unknown scene 'E'; valid values: A, B, C, D"),
    ],
)
def test_bad_settings_reach_the_terminal_of_lerobot_train(tmp_path, args, message):
    out = subprocess.run(
        [str(BIN / "lerobot-train"), *args, "--dataset.repo_id=local/none"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert out.returncode != 0
    assert message in out.stderr, out.stderr[-2000:]
