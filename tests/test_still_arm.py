"""A do-nothing baseline: a robot that never moves its arm completes no task, so no start state gives
a success away (a block held above the open drawer, say, would fall in when the hand opens)."""

from __future__ import annotations

import numpy as np
import pytest
from calvin_checkout_standin import write_standin_checkout

from gym_calvin.env import CalvinEnv
from gym_calvin.protocol.chains import LONG_HORIZON
from gym_calvin.protocol.task_specs import TASK_NAMES

# 60 steps are two simulated seconds: time for a released block to fall onto whatever is below it and
# come to rest, and for anything left unstable at the start to settle past an oracle's threshold,
# while 34 tasks x 3 policies x 2 seeds x 2 scenes keep the file to a couple of minutes on one core.
STEPS = 60
SEEDS = (0, 1)
CHAINS = (0, 1, 2, 3)
GRIPPER = 6  # the action's gripper entry
GRIPPER_ACTION = 14  # robot_obs: the gripper's last command, +1 open, -1 closed


def open_hand(obs: dict) -> np.ndarray:
    return np.eye(7, dtype=np.float32)[GRIPPER]


def closed_hand(obs: dict) -> np.ndarray:
    return -np.eye(7, dtype=np.float32)[GRIPPER]


def unchanged(obs: dict) -> np.ndarray:
    """No relative motion and the gripper's current command."""
    return obs["agent_pos"][GRIPPER_ACTION] * np.eye(7, dtype=np.float32)[GRIPPER]


STILL_POLICIES = {"open": open_hand, "closed": closed_hand, "unchanged": unchanged}


@pytest.fixture(params=["procedural", "calvin_checkout"])
def env_kwargs(request, tmp_path) -> dict:
    """Our procedural scene D, or CALVIN's own scene D from the stand-in checkout."""
    kwargs = {"scene": "D", "obs_type": "state"}
    if request.param == "calvin_checkout":
        kwargs["calvin_env_path"] = str(write_standin_checkout(tmp_path / "calvin_env"))
    return kwargs


def completed_subtasks(env: CalvinEnv, policy, **reset) -> int:
    """How many subtasks the episode completed within STEPS steps of `policy`."""
    obs, info = env.reset(**reset)
    for _ in range(STEPS):
        obs, _, terminated, truncated, info = env.step(policy(obs))
        if terminated or truncated:
            break
    return info["completed"]


def test_a_still_arm_completes_no_single_task(closing, env_kwargs):
    done = []
    for task in TASK_NAMES:
        env = closing(CalvinEnv(task=task, **env_kwargs))
        for name, policy in STILL_POLICIES.items():
            done += [(task, name, seed) for seed in SEEDS if completed_subtasks(env, policy, seed=seed)]
        env.close()
    assert not done, f"(task, still policy, seed) completed without moving the arm: {done}"


def test_a_still_arm_completes_no_chain_subtask(closing, env_kwargs):
    env = closing(CalvinEnv(task=LONG_HORIZON, **env_kwargs))
    done = [
        (index, name)
        for index in CHAINS
        for name, policy in STILL_POLICIES.items()
        if completed_subtasks(env, policy, options={"chain_index": index})
    ]
    assert not done, f"(chain, still policy) completed a subtask without moving the arm: {done}"
