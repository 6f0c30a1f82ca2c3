"""`--env.state_layout`: observation.state as the hub's CALVIN datasets store it, through lerobot-eval's rollout."""

from __future__ import annotations

import draccus
import numpy as np
import pytest
import torch
from lerobot.configs import FeatureType
from lerobot.envs import make_task_env
from lerobot.envs.utils import env_to_policy_features
from lerobot.policies.act.configuration_act import ACTConfig
from lerobot.policies.act.modeling_act import ACTPolicy
from lerobot.scripts.lerobot_eval import rollout
from test_env_eval import empty_policy_processors

from gym_calvin.config_errors import ConfigError
from gym_calvin.env_config import CalvinEnvConfig
from gym_calvin.env_processor import ENV_KEYS

TASK = "open_drawer"


def task_env(config: CalvinEnvConfig):
    return make_task_env(config, n_envs=1)


def collision_code_formula(robot_obs: np.ndarray) -> np.ndarray:
    """CollisionCode's state: robot_obs[:6] (tcp position, Euler angles), a zero, robot_obs[6] (gripper opening)."""
    return np.concatenate([robot_obs[:, :6], np.zeros((len(robot_obs), 1)), robot_obs[:, 6:7]], axis=1)


def test_collision_code_state_is_the_formula_of_robot_obs_at_reset_and_after_random_steps(closing):
    layout = closing(task_env(CalvinEnvConfig(task=TASK, obs_type="state", state_layout="collision_code")))
    plain = closing(task_env(CalvinEnvConfig(task=TASK, obs_type="state")))
    observation, _ = layout.reset(seed=[5])
    expected, _ = plain.reset(seed=[5])
    at_reset = observation["observation.state"]
    rng = np.random.default_rng(0)
    for step in range(5):
        if step:
            action = rng.uniform(-1, 1, size=(1, 7)).astype(np.float32)
            action[:, 6] = 1.0 if step % 2 else -1.0
            observation, *_ = layout.step(action)
            expected, *_ = plain.step(action)
        assert observation["observation.state"].shape == (1, 8) and observation["observation.state"].dtype == np.float32
        np.testing.assert_array_equal(
            observation["observation.state"], collision_code_formula(expected["observation.state"])
        )
        np.testing.assert_array_equal(
            observation["observation.environment_state"], expected["observation.environment_state"]
        )
    assert not np.allclose(observation["observation.state"][:, :3], at_reset[:, :3]), "the random steps moved the tool"


@pytest.mark.parametrize("obs_type", ["state", "pixels_agent_pos"])
def test_observation_space_and_policy_features_agree(obs_type, closing):
    args = [f"--task={TASK}", f"--obs_type={obs_type}", "--state_layout=collision_code"]
    config = draccus.parse(CalvinEnvConfig, args=args)
    space = closing(task_env(config)).single_observation_space
    # The config's declared features are the env's observations under LeRobot's keys (the env's own keys aside).
    declared = {config.features_map[key]: feature.shape for key, feature in config.features.items()}
    served = {key: box.shape for key, box in space.items() if key not in ENV_KEYS}
    assert served == {key: shape for key, shape in declared.items() if key != "action"}
    features = env_to_policy_features(config)
    assert features["observation.state"].shape == (8,) and features["observation.environment_state"].shape == (24,)


def test_a_tiny_act_reading_an_8_value_state_runs_an_episode_through_lerobots_rollout(closing):
    config = CalvinEnvConfig(task=TASK, obs_type="state", state_layout="collision_code", episode_length=4)
    features = env_to_policy_features(config)
    torch.manual_seed(0)
    act = ACTConfig(
        input_features={key: feature for key, feature in features.items() if feature.type is not FeatureType.ACTION},
        output_features={"action": features["action"]},
        chunk_size=4,
        n_action_steps=4,
        dim_model=16,
        n_heads=2,
        dim_feedforward=32,
        n_encoder_layers=1,
        n_decoder_layers=1,
        use_vae=False,
        device="cpu",
    )
    policy = ACTPolicy(act)
    states = []
    policy.model.encoder_robot_state_input_proj.register_forward_hook(lambda module, args, out: states.append(args[0]))
    vec = closing(task_env(config))
    out = rollout(vec, policy, *config.get_env_processors(), *empty_policy_processors(), seeds=[3])
    assert out["action"].shape == (1, 4, 7) and out["done"][0, -1]
    assert [tuple(state.shape) for state in states] == [(1, 8)]
    reset, _ = closing(task_env(config)).reset(seed=[3])
    torch.testing.assert_close(states[0], torch.from_numpy(reset["observation.state"]))


def test_bad_state_layout_is_refused_by_name():
    with pytest.raises(ConfigError, match="state_layout 'openpi'; valid values: robot_obs, collision_code"):
        CalvinEnvConfig(state_layout="openpi")
    with pytest.raises(ConfigError, match="joined_state .* needs state_layout 'robot_obs'"):
        CalvinEnvConfig(state_layout="collision_code", joined_state=True)
