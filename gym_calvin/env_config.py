"""`CalvinEnvConfig`: the `calvin` env type for LeRobot (`--env.type=calvin`).

`--env.task=long_horizon` evaluates CALVIN's 5-task chains as suite "calvin" (task_id 0; episode i
of lerobot-eval runs chain `(--seed + i) % 1000`). `--env.task=all_tasks`, one task name or a
comma-separated list of them evaluates each task from random valid start states as suite
"calvin_tasks", with task_id the task's index in `TASK_NAMES`. `--env.goal_type=image` replaces the
instruction by a goal image, `observation.images.goal`. `--env.joined_state=true` appends the scene's
state to `observation.state` (39 values, no `observation.environment_state`) for policies that read
only that key, trained on data with the same layout (`gym_calvin.data.labelled`).
`--env.state_layout=collision_code` gives `observation.state` as CollisionCode's CALVIN datasets store
it, 8 values: tool position and Euler angles, a zero, the gripper's opening (`gym_calvin.state_layouts`);
the default `robot_obs` is CALVIN's 15. The hub's other CALVIN layouts need only lerobot-eval's
`--rename_map` for their keys (and `--env.action_mode` where their actions are absolute).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import gymnasium as gym
from lerobot.configs import FeatureType, PolicyFeature
from lerobot.envs.configs import EnvConfig
from lerobot.utils.constants import ACTION, OBS_ENV_STATE, OBS_IMAGES, OBS_STATE

from gym_calvin import gym_id
from gym_calvin.env import ACTION_DIM, check_settings
from gym_calvin.goal_images import GOAL_TYPES, make_calvin_env
from gym_calvin.lerobot_compat import LazyAsyncVectorEnv, config_errors, freeze_after_episode_end
from gym_calvin.protocol.chains import LONG_HORIZON, max_episode_steps
from gym_calvin.protocol.results import CHAIN_SUITE, TASK_SUITE
from gym_calvin.protocol.task_specs import TASK_NAMES
from gym_calvin.sim.camera import GRIPPER_CAMERA, STATIC_CAMERA
from gym_calvin.sim.scene_obs import SCENE_OBS_DIM
from gym_calvin.state_layouts import ROBOT_OBS, check_state_layout, state_dim, wrap_state

ALL_TASKS = "all_tasks"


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


def _make_env(gym_id: str, kwargs: dict, state_layout: str, joined_state: bool) -> gym.Env:
    """`gym.make`, from this module so that async workers import gym_calvin (and its gym ids)."""
    return wrap_state(gym.make(gym_id, **kwargs), state_layout, joined_state)


@EnvConfig.register_subclass("calvin")
@dataclass
class CalvinEnvConfig(EnvConfig):
    """CALVIN tabletop: `task` is "long_horizon" (CALVIN's 5-task chains), "all_tasks" or a
    comma-separated list of single tasks; `goal_type` "language" (CALVIN's evaluation sentences),
    "train_language" (our training paraphrases) or "image"."""

    task: str = LONG_HORIZON
    goal_type: str = "language"
    scene: str = "D"
    fps: int = 30
    episode_length: int | None = None  # None: max_episode_steps(task)
    obs_type: str = "pixels_agent_pos"
    action_mode: str = "relative"
    renderer: str = "tiny"
    render_mode: str = "rgb_array"
    # Pixels of the videos' frames (the static camera seen from its pose); smaller is cheaper.
    render_size: int = STATIC_CAMERA["size"]
    joined_state: bool = False  # environment_state appended to agent_pos (observation.state)
    # observation.state as a published dataset stores it: "robot_obs" or "collision_code" (gym_calvin.state_layouts).
    state_layout: str = ROBOT_OBS
    # A calvin_env checkout to build CALVIN's own scenes from (else $CALVIN_ENV_PATH, else ours).
    calvin_env_path: str | None = None
    features: dict[str, PolicyFeature] = field(
        default_factory=lambda: {ACTION: PolicyFeature(type=FeatureType.ACTION, shape=(ACTION_DIM,))}
    )
    features_map: dict[str, str] = field(
        default_factory=lambda: {
            ACTION: ACTION,
            "agent_pos": OBS_STATE,
            "environment_state": OBS_ENV_STATE,
            "pixels/static": f"{OBS_IMAGES}.static",
            "pixels/gripper": f"{OBS_IMAGES}.gripper",
        }
    )

    def __post_init__(self):
        with config_errors("CalvinEnvConfig"):
            self._check()
        if self.episode_length is None:
            self.episode_length = max_episode_steps(self.task)
        state = (state_dim(self.state_layout, self.joined_state),)
        self.features["agent_pos"] = PolicyFeature(type=FeatureType.STATE, shape=state)
        if not self.joined_state:
            self.features["environment_state"] = PolicyFeature(type=FeatureType.ENV, shape=(SCENE_OBS_DIM,))
        if self.obs_type != "state":
            size = STATIC_CAMERA["size"]
            self.features["pixels/static"] = PolicyFeature(type=FeatureType.VISUAL, shape=(size, size, 3))
        if self.obs_type == "pixels_agent_pos":
            size = GRIPPER_CAMERA["size"]
            self.features["pixels/gripper"] = PolicyFeature(type=FeatureType.VISUAL, shape=(size, size, 3))
        if self.goal_type == "image":
            size = STATIC_CAMERA["size"]
            self.features["pixels/goal"] = PolicyFeature(type=FeatureType.VISUAL, shape=(size, size, 3))
            self.features_map["pixels/goal"] = f"{OBS_IMAGES}.goal"

    def _check(self) -> None:
        if self.task != LONG_HORIZON:
            parse_tasks(self.task)
        if self.goal_type not in GOAL_TYPES:
            raise ValueError(f"Unknown goal_type {self.goal_type!r}; valid values: {', '.join(GOAL_TYPES)}")
        check_settings(self.scene, self.obs_type, self.action_mode, self.renderer, self.render_size)
        check_state_layout(self.state_layout, self.joined_state)

    @property
    def tasks(self) -> tuple[str, ...]:
        """The single tasks of a task-suite run; () for long_horizon."""
        return () if self.task == LONG_HORIZON else parse_tasks(self.task)

    @property
    def gym_kwargs(self) -> dict:
        return {
            "scene": self.scene,
            "obs_type": self.obs_type,
            "action_mode": self.action_mode,
            "renderer": self.renderer,
            "render_mode": self.render_mode,
            "render_size": self.render_size,
            "max_episode_steps": self.episode_length,
            "goal_type": self.goal_type,
            "calvin_env_path": self.calvin_env_path,
        }

    def get_env_processors(self):
        """LeRobot's identity pipelines: `features_map` already names every observation with LeRobot's
        keys, and the env takes the policy's actions as they are (in `action_mode`)."""
        return super().get_env_processors()

    def create_envs(self, n_envs: int, use_async_envs: bool = False) -> dict[str, dict[int, gym.vector.VectorEnv]]:
        """{"calvin": {0: chains}} for long_horizon, else {"calvin_tasks": {TASK_NAMES index: task}}.

        In the synchronous envs (`use_async_envs=False`, or one env) each sub-env freezes once its
        episode ends (LeRobot's `FreezeAfterEpisodeEnd`), so a batch does not simulate, render goals or
        autoreset for episodes the rollout has finished with. Async envs do not freeze; they start their
        workers when first used, one task at a time.
        """
        if n_envs < 1:
            raise ValueError(f"n_envs must be at least 1, got {n_envs}")
        tasks = self.tasks or (LONG_HORIZON,)
        spaces = self._spaces(tasks[0]) if use_async_envs and n_envs > 1 else None
        envs = {task: self._vector_env(task, n_envs, spaces) for task in tasks}
        if self.task == LONG_HORIZON:
            return {CHAIN_SUITE: {0: envs[LONG_HORIZON]}}
        return {TASK_SUITE: {TASK_NAMES.index(task): env for task, env in envs.items()}}

    def _vector_env(self, task: str, n_envs: int, spaces: tuple | None):
        """Sync, or lazily started async (`spaces` given) vector env of `n_envs` copies of `task`."""
        kwargs = {"disable_env_checker": self.disable_env_checker, **self.gym_kwargs}
        make_env = functools.partial(_make_env, gym_id(task), kwargs, self.state_layout, self.joined_state)
        if spaces is not None:
            return LazyAsyncVectorEnv([make_env] * n_envs, *spaces)
        return gym.vector.SyncVectorEnv(
            [freeze_after_episode_end(make_env) for _ in range(n_envs)],
            autoreset_mode=gym.vector.AutoresetMode.NEXT_STEP,
        )

    def _spaces(self, task: str) -> tuple:
        """(observation_space, action_space, metadata) of a sub-env; the same for every task."""
        kwargs = {key: value for key, value in self.gym_kwargs.items() if key != "max_episode_steps"}
        env = make_calvin_env(task=task, **kwargs)
        env = wrap_state(env, self.state_layout, self.joined_state)
        try:
            return env.observation_space, env.action_space, env.metadata
        finally:
            env.close()
