"""The `calvin` env's preprocessor step: the current instruction as the policy's `task`.

LeRobot's env workers report `task_description` only at reset, so a chain's later instructions
travel in the observation (`gym_calvin.lerobot_sim`). This step, the first of the env's
preprocessor, decodes them into `task` and removes the keys that are the env's own (the encoded
instruction, and the video frame of a state-only env), so a policy sees the features it was trained on.
"""

from __future__ import annotations

from dataclasses import dataclass

from lerobot.configs import PipelineFeatureType
from lerobot.lerobot_types import TransitionKey
from lerobot.processor import ProcessorStep, ProcessorStepRegistry
from lerobot.utils.constants import OBS_IMAGES, OBS_PREFIX

from gym_calvin.lerobot_sim import INSTRUCTION, VIDEO_CAMERA, decode_instruction

INSTRUCTION_KEY = f"{OBS_PREFIX}{INSTRUCTION}"
VIDEO_KEY = f"{OBS_IMAGES}.{VIDEO_CAMERA}"
ENV_KEYS = (INSTRUCTION_KEY, VIDEO_KEY)


@ProcessorStepRegistry.register(name="calvin_instruction_processor")
@dataclass
class CalvinInstructionStep(ProcessorStep):
    """`task` from `observation.instruction`, and the env's own keys removed from the observation."""

    def __call__(self, transition):
        observation = dict(transition.get(TransitionKey.OBSERVATION) or {})
        encoded = observation.pop(INSTRUCTION_KEY, None)
        observation.pop(VIDEO_KEY, None)
        transition = {**transition, TransitionKey.OBSERVATION: observation}
        if encoded is not None:
            rows = encoded.reshape(-1, encoded.shape[-1]).cpu().numpy()
            tasks = [decode_instruction(row) for row in rows]
            data = dict(transition.get(TransitionKey.COMPLEMENTARY_DATA) or {})
            data["task"] = tasks if encoded.ndim > 1 else tasks[0]
            transition[TransitionKey.COMPLEMENTARY_DATA] = data
        return transition

    def transform_features(self, features):
        observed = {key: value for key, value in features[PipelineFeatureType.OBSERVATION].items()}
        for key in ENV_KEYS:
            observed.pop(key, None)
        return {**features, PipelineFeatureType.OBSERVATION: observed}
