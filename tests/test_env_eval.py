"""CALVIN's protocols inside lerobot-eval: chains by seed, the single-task suites, image goals."""

from __future__ import annotations

from functools import partial

import gymnasium as gym
import numpy as np
import pytest
import torch
from lerobot.envs import make_env
from lerobot.envs.utils import env_to_policy_features
from lerobot.processor import PolicyProcessorPipeline
from lerobot.processor.converters import policy_action_to_transition, transition_to_policy_action
from lerobot.scripts.lerobot_eval import rollout

from gym_calvin import episodes, lerobot_sim
from gym_calvin.config_errors import ConfigError
from gym_calvin.env import CalvinEnv
from gym_calvin.env_config import CalvinEnvConfig, parse_tasks
from gym_calvin.goal_images import GoalImages
from gym_calvin.protocol.chains import LONG_HORIZON, chain_index, get_sequences
from gym_calvin.protocol.language import EVAL_SENTENCES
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


def empty_policy_processors() -> tuple[PolicyProcessorPipeline, PolicyProcessorPipeline]:
    """A policy's pre- and postprocessor without steps, of the kinds lerobot-eval passes to its rollout."""
    post = PolicyProcessorPipeline(
        steps=[], to_transition=policy_action_to_transition, to_output=transition_to_policy_action
    )
    return PolicyProcessorPipeline(steps=[]), post


def run_rollout(vec, config, policy, seeds):
    """LeRobot's rollout with the env's own processors (as lerobot-eval builds them) and no policy processors."""
    return rollout(vec, policy, *config.get_env_processors(), *empty_policy_processors(), seeds=seeds)


def every_subtask_done_env(*args):
    """`lerobot_sim.make_env` in which every subtask succeeds at once; a worker process runs it too."""
    episodes.is_task_done = lambda task, start, now: True
    return lerobot_sim.make_env(*args)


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


@pytest.mark.parametrize("use_async_envs", [False, True])
def test_lerobot_rollout_runs_chains_by_seed_and_shows_each_new_instruction(monkeypatch, use_async_envs):
    """Every subtask succeeds at once: the policy must see the chain's 5 sentences in order, also when each
    env runs in a worker process (which reports its attributes only at reset)."""
    real_env_fns = lerobot_sim.env_fns

    def env_fns(*args, **kwargs):
        suites = real_env_fns(*args, **kwargs)
        return {
            suite: {
                task_id: [partial(every_subtask_done_env, *fn.args) for fn in fns] for task_id, fns in tasks.items()
            }
            for suite, tasks in suites.items()
        }

    monkeypatch.setattr(lerobot_sim, "env_fns", env_fns)
    # In-process envs replace the oracle of this process: restored when the test ends.
    monkeypatch.setattr(episodes, "is_task_done", episodes.is_task_done)
    chains = get_sequences()
    config = CalvinEnvConfig(task=LONG_HORIZON, obs_type="state")
    envs = make_env(config, n_envs=2, use_async_envs=use_async_envs)
    assert list(envs) == ["long_horizon"] and list(envs["long_horizon"]) == [0]
    vec = envs["long_horizon"][0]
    try:
        policy = RecordingPolicy()
        out = run_rollout(vec, config, policy, seeds=[1000, 1001])
    finally:
        vec.close()
    assert out["reward"].sum(dim=1).tolist() == [5.0, 5.0]
    assert out["success"].any(dim=1).tolist() == [True, True]
    for env_index in range(2):
        seen = [step[env_index] for step in policy.tasks[:5]]
        assert seen == [EVAL_SENTENCES[task] for task in chains[env_index][1]]
    # The env's own keys stay out of the policy's observation.
    assert "observation.instruction" not in policy.keys and "observation.images.video" not in policy.keys
    # The episodes report their chain and its completed subtasks, which eval_info.json keeps.
    assert out["metrics"]["completed_subtasks"][:, -1].tolist() == [5.0, 5.0]
    assert out["metrics"]["chain"][:, -1].tolist() == [0.0, 1.0]


def test_state_only_envs_give_lerobot_eval_video_frames_at_render_size(calvin_env):
    vec = calvin_env(CalvinEnvConfig(task="open_drawer", obs_type="state", render_size=48))
    for episode in range(lerobot_sim.VIDEO_EPISODES + 1):
        vec.reset(seed=[episode])
        frame = vec.call("render")[0]
        assert frame.shape == (48, 48, 3)
        # The episodes lerobot-eval films show the scene; later ones are not rendered.
        assert frame.any() == (episode < lerobot_sim.VIDEO_EPISODES)
    with pytest.raises(ConfigError, match="render_size"):
        CalvinEnvConfig(task="open_drawer", render_size=-1)


def test_camera_envs_videos_are_the_static_camera(calvin_env):
    vec = calvin_env(CalvinEnvConfig(task="open_drawer", obs_type="pixels_agent_pos"))
    obs, _ = vec.reset(seed=[0])
    np.testing.assert_array_equal(vec.call("render")[0], obs["observation.images.static"][0])
    assert "observation.images.video" not in obs


def test_joined_state_gives_policies_the_scene_in_observation_state(calvin_env):
    config = CalvinEnvConfig(task="open_drawer", obs_type="state", joined_state=True)
    features = env_to_policy_features(config)
    assert features["observation.state"].shape == (39,) and "observation.environment_state" not in features
    joined = calvin_env(config)
    apart = calvin_env(CalvinEnvConfig(task="open_drawer", obs_type="state"))
    observation, _ = joined.reset(seed=[3])
    expected, _ = apart.reset(seed=[3])
    assert "observation.environment_state" not in observation
    assert joined.single_observation_space["observation.state"].shape == (39,)
    np.testing.assert_array_equal(
        observation["observation.state"],
        np.concatenate([expected["observation.state"], expected["observation.environment_state"]], axis=1),
    )
    assert joined.call("task_description") == apart.call("task_description")


def test_single_task_suites_build_one_env_per_task_with_its_instruction():
    assert parse_tasks("all_tasks") == TASK_NAMES
    assert parse_tasks(" open_drawer, close_drawer ") == ("open_drawer", "close_drawer")
    for bad, message in (("open_drawer,fly", "bad names: \\['fly'\\]"), ("open_drawer,open_drawer", "twice")):
        with pytest.raises(ConfigError, match=message):
            CalvinEnvConfig(task=bad)
    listed = make_env(CalvinEnvConfig(task="open_drawer,close_drawer", obs_type="state"))
    try:
        assert {suite: list(tasks) for suite, tasks in listed.items()} == {
            "open_drawer": [TASK_NAMES.index("open_drawer")],
            "close_drawer": [TASK_NAMES.index("close_drawer")],
        }
    finally:
        for tasks in listed.values():
            for vec in tasks.values():
                vec.close()
    config = CalvinEnvConfig(task="all_tasks", obs_type="state")
    assert config.episode_length == 360
    envs = make_env(config, n_envs=1)
    try:
        assert list(envs) == ["all_tasks"]
        assert sorted(envs["all_tasks"]) == list(range(len(TASK_NAMES)))
        # Two seeds give two valid start states of the task; the same seed the same one.
        vec = envs["all_tasks"][TASK_NAMES.index("lift_red_block_table")]
        first, _ = vec.reset(seed=[1000])
        assert vec.call("task_description") == (EVAL_SENTENCES["lift_red_block_table"],)
        again, _ = vec.reset(seed=[1000])
        other, _ = vec.reset(seed=[1001])
        state = "observation.environment_state"
        np.testing.assert_array_equal(first[state], again[state])
        assert not np.allclose(first[state], other[state])
    finally:
        for vec in envs["all_tasks"].values():
            vec.close()


def test_image_goal_shows_the_task_done_and_replaces_the_instruction(calvin_env):
    config = CalvinEnvConfig(task="open_drawer", obs_type="pixels_static", goal_type="image")
    assert config.features["pixels/goal"].shape == (200, 200, 3)
    assert env_to_policy_features(config)["observation.images.goal"].shape == (3, 200, 200)
    assert "pixels/goal" not in CalvinEnvConfig(task="open_drawer").features_map
    vec = calvin_env(config)
    obs, _ = vec.reset(seed=[1000])
    static, goal = obs["observation.images.static"][0], obs["observation.images.goal"][0]
    assert goal.shape == (200, 200, 3) and goal.dtype == np.uint8
    assert vec.call("task_description") == ("",)
    changed = np.abs(goal.astype(int) - static.astype(int)).sum(-1) > 30
    assert changed.mean() > 0.05, "the goal shows the drawer open"
    # The goal stays fixed while the robot moves.
    obs, *_ = vec.step(np.tile(STILL, (1, 1)))
    np.testing.assert_array_equal(obs["observation.images.goal"][0], goal)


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


@pytest.mark.slow
def test_lerobot_eval_names_a_checkpoint_that_does_not_fit_the_env(tiny_mdt_checkpoint, tmp_path):
    """LeRobot's validate_checkpoint admits our checkpoints on our env's descriptor (the served-env test runs
    one) and names the feature when they do not fit: this one reads CALVIN's 15-value robot_obs, not the 39
    of joined_state."""
    import subprocess
    import sys
    from pathlib import Path

    command = [
        str(Path(sys.executable).parent / "lerobot-eval"),
        f"--policy.path={tiny_mdt_checkpoint}",
        "--env.type=calvin",
        "--env.task=open_drawer",
        "--env.obs_type=state",
        "--env.joined_state=true",
        "--eval.n_episodes=1",
        f"--output_dir={tmp_path / 'eval'}",
    ]
    run = subprocess.run(command, capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert run.returncode != 0
    assert "Checkpoint feature shape mismatch for observation.state: expected (15,), got (39,)" in run.stderr, (
        run.stderr[-3000:]
    )
