"""CALVIN's protocols inside lerobot-eval: chains by seed, the single-task suite, image goals."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
from lerobot.envs.utils import env_to_policy_features, preprocess_observation
from lerobot.scripts.lerobot_eval import rollout

from gym_calvin import episodes
from gym_calvin.env import CalvinEnv
from gym_calvin.env_config import CalvinEnvConfig, parse_tasks
from gym_calvin.goal_images import GoalImages
from gym_calvin.lerobot_compat import ConfigError
from gym_calvin.protocol.chains import LONG_HORIZON, chain_index, get_sequences
from gym_calvin.protocol.language import EVAL_SENTENCES
from gym_calvin.protocol.results import calvin_table
from gym_calvin.protocol.task_specs import TASK_NAMES

STILL = np.array([0, 0, 0, 0, 0, 0, 1], dtype=np.float32)


class RecordingPolicy(torch.nn.Module):
    """Holds still and records the instructions and observation keys lerobot-eval's rollout gives it."""

    def __init__(self):
        super().__init__()
        self.tasks: list[list[str]] = []
        self.keys: set[str] = set()

    def reset(self):
        self.tasks.clear()

    def select_action(self, observation: dict) -> torch.Tensor:
        self.tasks.append(list(observation["task"]))
        self.keys |= set(observation)
        return torch.from_numpy(np.tile(STILL, (len(observation["task"]), 1)))


def identity(x):
    return x


def run_rollout(vec, policy, seeds):
    return rollout(vec, policy, identity, identity, identity, identity, seeds=seeds)


def test_seeded_reset_runs_chain_seed_mod_1000_and_chain_index_still_wins(closing):
    chains = get_sequences()
    assert chain_index(1000) == 0 and chain_index(1042) == 42 and chain_index(7) == 7
    env = closing(CalvinEnv(task=LONG_HORIZON, obs_type="state"))
    _, info = env.reset(seed=1003)
    assert info["chain_index"] == 3 and info["tasks"] == chains[3][1]
    _, info = env.reset(seed=1003, options={"chain_index": 9})
    assert info["chain_index"] == 9
    with pytest.raises(ValueError, match="chain_index must be in"):
        env.reset(options={"chain_index": 1000})


def test_lerobot_rollout_runs_chains_by_seed_and_shows_each_new_instruction(monkeypatch, closing):
    """Every subtask succeeds at once: the policy must see the chain's 5 sentences in order."""
    monkeypatch.setattr(episodes, "is_task_done", lambda task, start, now: True)
    chains = get_sequences()
    envs = CalvinEnvConfig(task=LONG_HORIZON, obs_type="state").create_envs(n_envs=2)
    assert list(envs) == ["calvin"] and list(envs["calvin"]) == [0]
    vec = closing(envs["calvin"][0])
    policy = RecordingPolicy()
    out = run_rollout(vec, policy, seeds=[1000, 1001])
    assert out["reward"].sum(dim=1).tolist() == [5.0, 5.0]
    assert out["success"].any(dim=1).tolist() == [True, True]
    for env_index in range(2):
        seen = [step[env_index] for step in policy.tasks[:5]]
        assert seen == [EVAL_SENTENCES[task] for task in chains[env_index][1]]
    # The results table maps these episodes back to chains 0 and 1 by their seeds.
    eval_info = {"per_task": [{"task_group": "calvin", "task_id": 0, "metrics": {"sum_rewards": [5.0, 5.0]}}]}
    table = calvin_table(eval_info, seed=1000)
    assert table["avg_len"] == 5.0
    assert set(table["per_task"]) == set(chains[0][1]) | set(chains[1][1])


def test_the_env_configs_render_size_reaches_the_envs_video_frames(closing):
    envs = CalvinEnvConfig(task="open_drawer", obs_type="state", render_size=48).create_envs(n_envs=1)
    vec = closing(envs["calvin_tasks"][TASK_NAMES.index("open_drawer")])
    vec.reset(seed=[0])
    assert vec.call("render")[0].shape == (48, 48, 3)
    with pytest.raises(ConfigError, match="render_size"):
        CalvinEnvConfig(task="open_drawer", render_size=-1)


def test_joined_state_gives_policies_the_scene_in_observation_state(closing):
    config = CalvinEnvConfig(task="open_drawer", obs_type="state", joined_state=True)
    features = env_to_policy_features(config)
    assert features["observation.state"].shape == (39,) and "observation.environment_state" not in features
    joined = closing(config.create_envs(n_envs=1)["calvin_tasks"][TASK_NAMES.index("open_drawer")])
    apart = CalvinEnvConfig(task="open_drawer", obs_type="state").create_envs(n_envs=1)
    apart = closing(apart["calvin_tasks"][TASK_NAMES.index("open_drawer")])
    observation, _ = joined.reset(seed=[3])
    expected, _ = apart.reset(seed=[3])
    assert set(observation) == {"agent_pos"} and joined.single_observation_space["agent_pos"].shape == (39,)
    np.testing.assert_array_equal(
        observation["agent_pos"], np.concatenate([expected["agent_pos"], expected["environment_state"]], axis=1)
    )
    batch = preprocess_observation(observation)
    assert batch["observation.state"].shape == (1, 39) and "observation.environment_state" not in batch
    assert joined.call("task_description") == apart.call("task_description")


def test_all_tasks_suite_builds_one_env_per_task_with_its_instruction():
    assert parse_tasks("all_tasks") == TASK_NAMES
    assert parse_tasks(" open_drawer, close_drawer ") == ("open_drawer", "close_drawer")
    for bad, message in (("open_drawer,fly", "bad names: \\['fly'\\]"), ("open_drawer,open_drawer", "twice")):
        with pytest.raises(ConfigError, match=message):
            CalvinEnvConfig(task=bad)
    config = CalvinEnvConfig(task="all_tasks", obs_type="state")
    assert config.episode_length == 360
    envs = config.create_envs(n_envs=1)
    try:
        assert list(envs) == ["calvin_tasks"]
        assert sorted(envs["calvin_tasks"]) == list(range(len(TASK_NAMES)))
        for task_id, vec in envs["calvin_tasks"].items():
            assert vec.call("task") == (TASK_NAMES[task_id],)
        # Two seeds give two valid start states of the task; the same seed the same one.
        vec = envs["calvin_tasks"][TASK_NAMES.index("lift_red_block_table")]
        first, _ = vec.reset(seed=[1000])
        assert vec.call("task_description") == (EVAL_SENTENCES["lift_red_block_table"],)
        again, _ = vec.reset(seed=[1000])
        other, _ = vec.reset(seed=[1001])
        np.testing.assert_array_equal(first["environment_state"], again["environment_state"])
        assert not np.allclose(first["environment_state"], other["environment_state"])
    finally:
        for vec in envs["calvin_tasks"].values():
            vec.close()


def test_image_goal_shows_the_task_done_and_replaces_the_instruction(closing):
    config = CalvinEnvConfig(task="open_drawer", obs_type="pixels_static", goal_type="image")
    assert config.features["pixels/goal"].shape == (200, 200, 3)
    assert env_to_policy_features(config)["observation.images.goal"].shape == (3, 200, 200)
    assert "pixels/goal" not in CalvinEnvConfig(task="open_drawer").features_map
    vec = closing(config.create_envs(n_envs=1)["calvin_tasks"][TASK_NAMES.index("open_drawer")])
    obs, info = vec.reset(seed=[1000])
    static, goal = obs["pixels"]["static"][0], obs["pixels"]["goal"][0]
    assert goal.shape == (200, 200, 3) and goal.dtype == np.uint8
    assert info["goal_reached"].tolist() == [True]
    assert vec.call("task_description") == ("",)
    changed = np.abs(goal.astype(int) - static.astype(int)).sum(-1) > 30
    assert changed.mean() > 0.05, "the goal shows the drawer open"
    assert preprocess_observation(obs)["observation.images.goal"].shape == (1, 3, 200, 200)
    # The goal stays fixed while the robot moves.
    obs, *_ = vec.step(np.tile(STILL, (1, 1)))
    np.testing.assert_array_equal(obs["pixels"]["goal"][0], goal)


def test_chain_goal_image_switches_with_the_subtask_and_is_rendered_when_it_starts(monkeypatch, closing):
    """Subtask switches show the next goal, rendered only then; the goals come from a stub renderer here."""
    monkeypatch.setattr(episodes, "is_task_done", lambda task, start, now: True)
    env = closing(GoalImages(CalvinEnv(task=LONG_HORIZON, obs_type="state")))
    started, rendered = [], []

    def next_goal(task):
        rendered.append(task)
        k = len(rendered) - 1
        return np.full((200, 200, 3), k, dtype=np.uint8), k != 2

    monkeypatch.setattr(env._renderer, "start", lambda scene_obs, robot_obs, rng: started.append(scene_obs.shape))
    monkeypatch.setattr(env._renderer, "next_goal", next_goal)
    obs, info = env.reset(seed=1000)
    tasks = get_sequences()[0][1]
    assert started == [(24,)] and rendered == [tasks[0]], "only the first subtask's goal at reset"
    assert obs["pixels"]["goal"][0, 0, 0] == 0 and info["goal_reached"]
    goals, reached = [], []
    for k in range(4):
        obs, _, _, _, info = env.step(STILL)
        assert rendered == list(tasks[: k + 2])
        goals.append(int(obs["pixels"]["goal"][0, 0, 0]))
        reached.append(info["goal_reached"])
    assert goals == [1, 2, 3, 4] and reached == [True, False, True, True]
    assert env.task_description == ""


def test_bad_goal_type_is_named():
    with pytest.raises(ConfigError, match="goal_type 'video'"):
        CalvinEnvConfig(goal_type="video")
    with pytest.raises(ValueError, match="goal_type 'video'"):
        CalvinEnv(task="open_drawer", goal_type="video")
    with pytest.raises(ValueError, match="goal_type 'video'"):
        gym.make("gym_calvin/open_drawer-v0", goal_type="video")


def test_gym_make_with_image_goals_wraps_the_env(closing):
    env = closing(gym.make("gym_calvin/open_drawer-v0", obs_type="state", goal_type="image"))
    assert isinstance(env.unwrapped, CalvinEnv) and env.unwrapped.goal_type == "language"
    assert set(env.observation_space["pixels"].spaces) == {"goal"}
    assert env.get_wrapper_attr("task_description") == ""
