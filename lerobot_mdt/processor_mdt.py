"""Pre/post-processing pipelines of MDT: LeRobot's default steps plus an offline goal tokenizer."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import open_clip
import torch
from lerobot.configs import FeatureType, PipelineFeatureType, PolicyFeature
from lerobot.processor import (
    ObservationProcessorStep,
    PolicyAction,
    PolicyActionProcessorStep,
    PolicyProcessorPipeline,
    ProcessorStepRegistry,
    TransitionKey,
    make_default_policy_processor_steps,
    make_policy_processor_pipelines,
)
from lerobot.utils.constants import OBS_LANGUAGE_ATTENTION_MASK, OBS_LANGUAGE_TOKENS

from .configuration_mdt import MDTConfig
from .encoders import resolve_sentence_encoder

TOKENIZER_STEP_NAME = "mdt_goal_tokenizer"
BINARY_GRIPPER_STEP_NAME = "mdt_binary_gripper"


@dataclass
@ProcessorStepRegistry.register(name=TOKENIZER_STEP_NAME)
class MDTGoalTokenizerStep(ObservationProcessorStep):
    """Tokenizes the `task` string for MDT's frozen language encoder, without the network.

    kind "clip" uses open_clip's bundled BPE vocabulary; kind "sentence_transformer" the tokenizer
    stored next to the local sentence encoder. An empty task still gets tokens (CLIP start/end):
    the policy decides "no language" from the string itself.
    """

    kind: str = "clip"
    clip_model: str = "ViT-B-32"
    sentence_encoder_path: str | None = None
    max_length: int = 77
    _tokenizer: Any = field(default=None, init=False, repr=False)

    def __post_init__(self):
        if self.kind == "clip":
            self._tokenizer = open_clip.get_tokenizer(self.clip_model)
        elif self.kind == "sentence_transformer":
            from transformers import AutoTokenizer

            self._tokenizer = AutoTokenizer.from_pretrained(resolve_sentence_encoder(self.sentence_encoder_path))
        else:
            raise ValueError(f"unknown tokenizer kind {self.kind!r}; valid: 'clip', 'sentence_transformer'")

    @classmethod
    def for_config(cls, config: MDTConfig) -> MDTGoalTokenizerStep:
        """The tokenizer of `config`'s language tower."""
        return cls(
            kind=config.language_encoder,
            clip_model=config.clip_text_model,
            sentence_encoder_path=config.sentence_encoder_path,
            max_length=config.max_text_tokens,
        )

    def tokenize(self, texts: list[str]) -> tuple[torch.Tensor, torch.Tensor]:
        if self.kind == "clip":
            tokens = self._tokenizer(texts, context_length=self.max_length)
            return tokens, tokens != 0
        out = self._tokenizer(
            texts, max_length=self.max_length, truncation=True, padding="max_length", return_tensors="pt"
        )
        return out["input_ids"], out["attention_mask"].bool()

    def observation(self, observation: dict) -> dict:
        data = self.transition.get(TransitionKey.COMPLEMENTARY_DATA) or {}
        task = data.get("task")
        if task is None:
            return observation
        texts = [task] if isinstance(task, str) else list(task)
        tokens, mask = self.tokenize(texts)
        device = next((v.device for v in observation.values() if isinstance(v, torch.Tensor)), None)
        observation = dict(observation)
        observation[OBS_LANGUAGE_TOKENS] = tokens.to(device) if device is not None else tokens
        observation[OBS_LANGUAGE_ATTENTION_MASK] = mask.to(device) if device is not None else mask
        return observation

    def get_config(self) -> dict[str, Any]:
        return {
            "kind": self.kind,
            "clip_model": self.clip_model,
            "sentence_encoder_path": self.sentence_encoder_path,
            "max_length": self.max_length,
        }

    def transform_features(
        self, features: dict[PipelineFeatureType, dict[str, PolicyFeature]]
    ) -> dict[PipelineFeatureType, dict[str, PolicyFeature]]:
        for key in (OBS_LANGUAGE_TOKENS, OBS_LANGUAGE_ATTENTION_MASK):
            features[PipelineFeatureType.OBSERVATION].setdefault(
                key, PolicyFeature(type=FeatureType.LANGUAGE, shape=(self.max_length,))
            )
        return features


@dataclass
@ProcessorStepRegistry.register(name=BINARY_GRIPPER_STEP_NAME)
class MDTBinaryGripperStep(PolicyActionProcessorStep):
    """Sets the gripper dimension (`index`) of unnormalised actions to `open` where it is >= `threshold`
    and to `close` elsewhere: CALVIN's +1 / -1 (`MDTConfig.binary_gripper`)."""

    index: int = -1
    threshold: float = 0.0
    open: float = 1.0
    close: float = -1.0

    def action(self, action: PolicyAction) -> PolicyAction:
        action = action.clone()
        gripper = action[..., self.index]
        action[..., self.index] = torch.where(gripper >= self.threshold, self.open, self.close).to(action.dtype)
        return action

    def get_config(self) -> dict[str, Any]:
        return {"index": self.index, "threshold": self.threshold, "open": self.open, "close": self.close}

    def transform_features(
        self, features: dict[PipelineFeatureType, dict[str, PolicyFeature]]
    ) -> dict[PipelineFeatureType, dict[str, PolicyFeature]]:
        return features


def make_mdt_pre_post_processors(
    config: MDTConfig,
    dataset_stats: dict[str, dict[str, torch.Tensor]] | None = None,
    dataset_meta: Any = None,
) -> tuple[
    PolicyProcessorPipeline[dict[str, Any], dict[str, Any]],
    PolicyProcessorPipeline[PolicyAction, PolicyAction],
]:
    """rename -> batch -> goal tokenizer -> device -> normalize; unnormalize [-> binary gripper] -> cpu.

    The default steps keep LeRobot's names (lerobot-eval and fine-tuning override them by name).
    """
    steps = make_default_policy_processor_steps(config, dataset_stats)
    tokenizer = MDTGoalTokenizerStep.for_config(config)
    return make_policy_processor_pipelines(
        input_steps=[steps.rename_observations, steps.add_batch_dim, tokenizer, steps.to_device, steps.normalize],
        output_steps=[
            steps.unnormalize,
            *([MDTBinaryGripperStep()] if config.binary_gripper else []),
            steps.to_cpu,
        ],
    )
