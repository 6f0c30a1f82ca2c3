"""`CalvinEnvConfig`: the `calvin` env type for LeRobot (`--env.type=calvin`).

LeRobot builds its envs from `sim_settings()`, through our simulator integration
(`gym_calvin.lerobot_sim`, installed when this module is imported). `--env.task=long_horizon` evaluates
CALVIN's 5-task chains as suite "long_horizon" (task_id 0; episode i of lerobot-eval runs chain
`(--seed + i) % 1000`). `--env.task=all_tasks` evaluates each of the 34 tasks from random valid start
states as suite "all_tasks", with task_id the task's index in `TASK_NAMES`; one task name or a
comma-separated list of them gives a suite per task, named after it, with the same task_id.
`--env.goal_type=image` replaces the instruction by a goal image, `observation.images.goal`.
`--env.joined_state=true` appends the scene's state to `observation.state` (39 values, no
`observation.environment_state`) for policies that read only that key, trained on data with the same
layout (`gym_calvin.data.labelled`). `--env.state_layout=collision_code` gives `observation.state` as
CollisionCode's CALVIN datasets store it, 8 values: tool position and Euler angles, a zero, the gripper's
opening (`gym_calvin.state_layouts`); the default `robot_obs` is CALVIN's 15. The hub's other CALVIN
layouts need only lerobot-eval's `--rename_map` for their keys (and `--env.action_mode` where their
actions are absolute).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from lerobot.configs import FeatureType, PolicyFeature
from lerobot.envs.configs import EnvConfig
from lerobot.processor import PolicyProcessorPipeline
from lerobot.utils.constants import ACTION, OBS_ENV_STATE, OBS_IMAGES, OBS_STATE

from gym_calvin import lerobot_sim
from gym_calvin.config_errors import config_errors
from gym_calvin.env import ACTION_DIM, check_settings
from gym_calvin.env_processor import CalvinInstructionStep
from gym_calvin.goal_images import GOAL_TYPES
from gym_calvin.lerobot_sim import ALL_TASKS, parse_tasks
from gym_calvin.protocol.chains import LONG_HORIZON, max_episode_steps
from gym_calvin.sim.camera import GRIPPER_CAMERA, STATIC_CAMERA
from gym_calvin.sim.scene_obs import SCENE_OBS_DIM
from gym_calvin.state_layouts import ROBOT_OBS, check_state_layout, state_dim

__all__ = ["ALL_TASKS", "CalvinEnvConfig", "parse_tasks"]

lerobot_sim.install()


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

    def sim_settings(self) -> dict:
        """The `calvin` integration's settings (`gym_calvin.lerobot_sim`), as a server's YAML `sim` gives them."""
        return {
            "type": lerobot_sim.SIM_TYPE,
            "task": self.task,
            "fps": self.fps,
            "kwargs": {
                "gym_kwargs": self.gym_kwargs,
                "state_layout": self.state_layout,
                "joined_state": self.joined_state,
                "disable_env_checker": self.disable_env_checker,
            },
        }

    def get_env_processors(self):
        """The instruction of the current subtask as the policy's `task` (`gym_calvin.env_processor`); the env
        takes the policy's actions as they are (in `action_mode`)."""
        return PolicyProcessorPipeline(steps=[CalvinInstructionStep()]), PolicyProcessorPipeline(steps=[])
