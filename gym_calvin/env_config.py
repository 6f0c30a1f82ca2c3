"""`CalvinEnvConfig`: the `calvin` env type for LeRobot (`--env.type=calvin`)."""

from __future__ import annotations

from dataclasses import dataclass, field

from lerobot.configs import FeatureType, PolicyFeature
from lerobot.envs.configs import EnvConfig
from lerobot.utils.constants import ACTION, OBS_ENV_STATE, OBS_IMAGES, OBS_STATE

from gym_calvin.assets import SCENES
from gym_calvin.env import (
    ACTION_DIM,
    ACTION_MODES,
    CHAIN_LENGTH,
    GRIPPER_CAMERA,
    LONG_HORIZON,
    OBS_TYPES,
    RENDERERS,
    ROBOT_OBS_DIM,
    STATIC_CAMERA,
    SUBTASK_MAX_STEPS,
)
from gym_calvin.scene import SCENE_OBS_DIM
from gym_calvin.tasks import TASK_NAMES


def max_episode_steps(task: str) -> int:
    """A chain gets 360 steps for each of its 5 subtasks, a single task 360."""
    return CHAIN_LENGTH * SUBTASK_MAX_STEPS if task == LONG_HORIZON else SUBTASK_MAX_STEPS


@EnvConfig.register_subclass("calvin")
@dataclass
class CalvinEnvConfig(EnvConfig):
    """CALVIN tabletop: `task` is "long_horizon" (CALVIN's 5-task chains) or one of the 34 tasks."""

    task: str = LONG_HORIZON
    scene: str = "D"
    fps: int = 30
    episode_length: int | None = None  # None: max_episode_steps(task)
    obs_type: str = "pixels_agent_pos"
    action_mode: str = "relative"
    renderer: str = "tiny"
    render_mode: str = "rgb_array"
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
        for name, value, choices in (
            ("task", self.task, (LONG_HORIZON, *TASK_NAMES)),
            ("scene", self.scene, SCENES),
            ("obs_type", self.obs_type, OBS_TYPES),
            ("action_mode", self.action_mode, ACTION_MODES),
            ("renderer", self.renderer, RENDERERS),
        ):
            if value not in choices:
                raise ValueError(f"Unknown calvin env {name} {value!r}; valid values: {', '.join(choices)}")
        if self.episode_length is None:
            self.episode_length = max_episode_steps(self.task)
        self.features["agent_pos"] = PolicyFeature(type=FeatureType.STATE, shape=(ROBOT_OBS_DIM,))
        self.features["environment_state"] = PolicyFeature(type=FeatureType.ENV, shape=(SCENE_OBS_DIM,))
        if self.obs_type != "state":
            size = STATIC_CAMERA["size"]
            self.features["pixels/static"] = PolicyFeature(type=FeatureType.VISUAL, shape=(size, size, 3))
        if self.obs_type == "pixels_agent_pos":
            size = GRIPPER_CAMERA["size"]
            self.features["pixels/gripper"] = PolicyFeature(type=FeatureType.VISUAL, shape=(size, size, 3))

    @property
    def gym_kwargs(self) -> dict:
        return {
            "scene": self.scene,
            "obs_type": self.obs_type,
            "action_mode": self.action_mode,
            "renderer": self.renderer,
            "render_mode": self.render_mode,
            "max_episode_steps": self.episode_length,
        }
