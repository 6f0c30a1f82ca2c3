"""Layouts of the env's `agent_pos` (LeRobot's `observation.state`) that a key rename cannot make.

`robot_obs` is CALVIN's 15 values as the env gives them; `collision_code` is the 8 values of
CollisionCode's CALVIN LeRobotDatasets; `joined_state` appends the scene's 24 values to robot_obs,
the layout of `gym_calvin.data.labelled`'s datasets. `CalvinEnvConfig` picks one with wrappers from here.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from gym_calvin.sim.scene_obs import SCENE_OBS_DIM

ROBOT_OBS = "robot_obs"
COLLISION_CODE = "collision_code"
STATE_LAYOUTS = (ROBOT_OBS, COLLISION_CODE)

# robot_obs (docs/calvin.md): 0-2 tcp position, 3-5 tcp Euler angles, 6 gripper opening width,
# 7-13 the arm's joints, 14 the last gripper command.
TCP_POSE = slice(0, 6)
GRIPPER_OPENING = slice(6, 7)
COLLISION_CODE_DIM = 8


def check_state_layout(state_layout: str, joined_state: bool) -> None:
    if state_layout not in STATE_LAYOUTS:
        raise ValueError(f"Unknown state_layout {state_layout!r}; valid values: {', '.join(STATE_LAYOUTS)}")
    if joined_state and state_layout != ROBOT_OBS:
        raise ValueError(f"joined_state appends the scene to robot_obs; it needs state_layout {ROBOT_OBS!r}")


def state_dim(state_layout: str, joined_state: bool) -> int:
    """The length of `agent_pos` in this layout."""
    # Imported here: the hub layouts' writer uses `collision_code_state` without the simulator.
    from gym_calvin.env import ROBOT_OBS_DIM

    if state_layout == COLLISION_CODE:
        return COLLISION_CODE_DIM
    return ROBOT_OBS_DIM + SCENE_OBS_DIM if joined_state else ROBOT_OBS_DIM


def collision_code_state(robot_obs: np.ndarray) -> np.ndarray:
    """[tcp position (3), tcp Euler angles (3), 0, gripper opening] from robot_obs (last axis)."""
    zero = np.zeros_like(robot_obs[..., :1])
    return np.concatenate([robot_obs[..., TCP_POSE], zero, robot_obs[..., GRIPPER_OPENING]], axis=-1)


class CollisionCodeState(gym.ObservationWrapper):
    """`agent_pos` as the 8 values of `collision_code_state`."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        parts = dict(env.observation_space.spaces)
        robot = parts["agent_pos"]
        low, high = collision_code_state(robot.low), collision_code_state(robot.high)
        parts["agent_pos"] = gym.spaces.Box(low, high, dtype=np.float32)
        self.observation_space = gym.spaces.Dict(parts)

    def observation(self, observation: dict) -> dict:
        return {**observation, "agent_pos": collision_code_state(observation["agent_pos"])}


class JoinedState(gym.ObservationWrapper):
    """`agent_pos` followed by `environment_state` as one `agent_pos`, the layout of play data
    written with `joined_state`."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        parts = dict(env.observation_space.spaces)
        robot, scene = parts.pop("agent_pos"), parts.pop("environment_state")
        low, high = np.concatenate([robot.low, scene.low]), np.concatenate([robot.high, scene.high])
        parts["agent_pos"] = gym.spaces.Box(low, high, dtype=np.float32)
        self.observation_space = gym.spaces.Dict(parts)

    def observation(self, observation: dict) -> dict:
        observation = dict(observation)
        scene = observation.pop("environment_state")
        observation["agent_pos"] = np.concatenate([observation["agent_pos"], scene])
        return observation


def wrap_state(env: gym.Env, state_layout: str, joined_state: bool) -> gym.Env:
    """`env` with `agent_pos` in the layout (`check_state_layout` has passed)."""
    if state_layout == COLLISION_CODE:
        return CollisionCodeState(env)
    return JoinedState(env) if joined_state else env
