"""CALVIN as a simulator integration of LeRobot 0.7 (`lerobot.sim.integrations.calvin`).

LeRobot builds every env from its config's `sim_settings()`: `type` names a module of
`lerobot.sim.integrations`, which gives `env_fns` (factories of single envs, as
`{suite: {task_id: [factory, ...]}}`), `sim_settings` (a suite's fps, control mode and names) and
`canonical_observation`. That package has no entry point for plugins, so `install()` enters this
module in `sys.modules` under the integration's name, which `importlib.import_module` then finds; the
`calvin` env type calls it on import, and LeRobot's plugin discovery imports that. A process that runs
LeRobot's env classes without our plugin (e.g. `lerobot-env-server`) needs `python -m gym_calvin.serve`,
which installs it first. The env's factories are module-level functions here, so worker processes
import them by name.

Suites are what `--env.task` names, because `make_env` asks for each comma-separated part of it:
"long_horizon" (task id 0), "all_tasks" (task ids `TASK_NAMES` indices) and each task by name (its
index). Each env is wrapped in `LeRobotCalvinEnv`, the outermost layer that LeRobot reads:
- `task_description` is the current subtask's instruction. LeRobot copies that attribute from a worker
  process only at reset, so the observation also carries it, as UTF-8 bytes in `instruction`; the env
  preprocessor (`gym_calvin.env_processor`) hands it to the policy as `task` and drops the key.
- `info["metrics"]` holds the completed subtasks and the chain index, which lerobot-eval keeps per episode.
- A state-only env (no camera) adds the static camera's view at `render_size` as `pixels/video`, since
  lerobot-eval's videos come from the first RGB observation; the env preprocessor drops it too. lerobot-eval
  films the first `VIDEO_EPISODES` episodes of each task, so an env renders its own first that many (an
  env of a batch runs every B-th episode) and then gives a blank frame: rendering every step would cost
  more than the physics.
"""

from __future__ import annotations

import sys
from functools import partial

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from lerobot.sim.integrations.utils import canonical_observation

from gym_calvin import gym_id
from gym_calvin.data.dataset import ENVIRONMENT_STATE_NAMES, FPS, ROBOT_TYPE, STATE_NAMES
from gym_calvin.protocol.chains import LONG_HORIZON
from gym_calvin.protocol.task_specs import TASK_NAMES
from gym_calvin.sim.action_modes import get_action_mode
from gym_calvin.state_layouts import ROBOT_OBS, wrap_state

__all__ = ["canonical_observation", "env_fns", "install", "sim_settings"]

SIM_TYPE = "calvin"
MODULE_NAME = f"lerobot.sim.integrations.{SIM_TYPE}"
ALL_TASKS = "all_tasks"
INSTRUCTION = "instruction"  # observation key of the encoded instruction: observation.instruction
INSTRUCTION_BYTES = 256  # longer than any of CALVIN's sentences and our paraphrases (UTF-8)
VIDEO_CAMERA = "video"  # the camera a state-only env adds for lerobot-eval's videos
VIDEO_EPISODES = 10  # the episodes of a task that lerobot-eval films (its max_episodes_rendered)


def install() -> None:
    """Make this module LeRobot's `calvin` integration, in this process."""
    import lerobot.sim.integrations as integrations

    module = sys.modules[__name__]
    sys.modules.setdefault(MODULE_NAME, module)
    setattr(integrations, SIM_TYPE, sys.modules[MODULE_NAME])


def parse_tasks(task: str) -> tuple[str, ...]:
    """The single tasks `task` names: "all_tasks" (CALVIN's 34), one task or a comma-separated list."""
    if task == ALL_TASKS:
        return TASK_NAMES
    names = tuple(name.strip() for name in task.split(",") if name.strip())
    unknown = [name for name in names if name not in TASK_NAMES]
    if not names or unknown:
        raise ValueError(
            f"Unknown calvin env task {task!r} (bad names: {unknown}); valid values: {LONG_HORIZON}, {ALL_TASKS}, "
            f"or a comma-separated list of: {', '.join(TASK_NAMES)}"
        )
    if len(set(names)) != len(names):
        raise ValueError(f"calvin env task {task!r} names a task twice")
    return names


def suites(task: str) -> dict[str, dict[int, str]]:
    """{suite: {task_id: CALVIN task}} of an `--env.task` value (see the module docstring)."""
    if task == LONG_HORIZON:
        return {LONG_HORIZON: {0: LONG_HORIZON}}
    if task == ALL_TASKS:
        return {ALL_TASKS: dict(enumerate(TASK_NAMES))}
    return {name: {TASK_NAMES.index(name): name} for name in parse_tasks(task)}


def encode_instruction(text: str) -> np.ndarray:
    """`text` as `INSTRUCTION_BYTES` UTF-8 bytes, zero-padded."""
    data = text.encode()
    if len(data) > INSTRUCTION_BYTES or b"\0" in data:
        raise ValueError(f"an instruction must be at most {INSTRUCTION_BYTES} UTF-8 bytes, without NUL: {text!r}")
    encoded = np.zeros(INSTRUCTION_BYTES, dtype=np.uint8)
    encoded[: len(data)] = np.frombuffer(data, dtype=np.uint8)
    return encoded


def decode_instruction(encoded) -> str:
    """The text of `encode_instruction`'s bytes (any numeric array of them)."""
    data = bytes(int(round(float(value))) for value in np.asarray(encoded).reshape(-1))
    return data.rstrip(b"\0").decode()


class LeRobotCalvinEnv(gym.Wrapper):
    """A CALVIN env as LeRobot's `LocalVectorEnv` reads it (see the module docstring)."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        parts = dict(env.observation_space.spaces)
        self._video = "pixels" not in parts
        if self._video:
            size = env.unwrapped.render_size
            parts["pixels"] = spaces.Dict({VIDEO_CAMERA: spaces.Box(0, 255, (size, size, 3), np.uint8)})
        parts[INSTRUCTION] = spaces.Box(0, 255, (INSTRUCTION_BYTES,), np.uint8)
        self.observation_space = spaces.Dict(parts)
        self._reset_once = False
        self._episodes = 0

    @property
    def task_description(self) -> str:
        """The current instruction; "" before the first reset, when LeRobot's workers read it first."""
        return self.env.get_wrapper_attr("task_description") if self._reset_once else ""

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        self._reset_once = True
        self._episodes += 1
        return self._observation(obs), self._info(info)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        return self._observation(obs), reward, terminated, truncated, self._info(info)

    def _observation(self, obs: dict) -> dict:
        obs = {**obs, INSTRUCTION: encode_instruction(self.task_description)}
        if self._video:
            space = self.observation_space["pixels"][VIDEO_CAMERA]
            filmed = self._episodes <= VIDEO_EPISODES
            obs["pixels"] = {VIDEO_CAMERA: self.env.unwrapped.render() if filmed else np.zeros(space.shape, np.uint8)}
        return obs

    @staticmethod
    def _info(info: dict) -> dict:
        chain = info.get("chain_index", -1)  # -1: the episode is not one of CALVIN's chains
        metrics = {"completed_subtasks": float(info["completed"])}
        if chain >= 0:
            metrics["chain"] = float(chain)
        return {**info, "metrics": metrics}


def make_env(task: str, gym_kwargs: dict, state_layout: str, joined_state: bool, disable_env_checker: bool) -> gym.Env:
    """One env of CALVIN `task` (long_horizon or a task name) as LeRobot reads it."""
    env = gym.make(gym_id(task), disable_env_checker=disable_env_checker, **gym_kwargs)
    return LeRobotCalvinEnv(wrap_state(env, state_layout, joined_state))


def env_fns(
    task: str,
    n_envs: int,
    gym_kwargs: dict | None = None,
    state_layout: str = ROBOT_OBS,
    joined_state: bool = False,
    disable_env_checker: bool = True,
    **_,
) -> dict[str, dict[int, list]]:
    """`n_envs` factories of each task of each suite `task` names."""
    settings = (dict(gym_kwargs or {}), state_layout, joined_state, disable_env_checker)
    return {
        suite: {task_id: [partial(make_env, name, *settings)] * n_envs for task_id, name in tasks.items()}
        for suite, tasks in suites(task).items()
    }


def sim_settings(
    suite: str,
    gym_kwargs: dict | None = None,
    state_layout: str = ROBOT_OBS,
    joined_state: bool = False,
    **_,
) -> dict:
    """A suite's fps, control mode (relative steps are `delta`, target poses `eef_pose`), component names
    and robot type; every suite has the same."""
    action_mode = get_action_mode((gym_kwargs or {}).get("action_mode", "relative"))
    if state_layout != ROBOT_OBS:
        state_names: tuple[str, ...] = ()  # the layout's own positions, named state_<i> by LeRobot
    else:
        state_names = tuple(STATE_NAMES) + (tuple(ENVIRONMENT_STATE_NAMES) if joined_state else ())
    return {
        "fps": FPS,
        "control_mode": "delta" if action_mode.is_relative else "eef_pose",
        "state_names": state_names,
        "action_names": tuple(action_mode.names),
        "robot_type": ROBOT_TYPE,
    }
