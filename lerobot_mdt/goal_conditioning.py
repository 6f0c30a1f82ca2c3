"""`GoalConditioning`: what MDT's goal token is made from, for training and acting.

A goal is a language instruction (a non-empty `task`) or a goal frame: a future frame of the same
episode, seen as its static image (`goal.image`) or, in the state presets, as its raw states
(`goal.state`, `goal.environment_state`). This module holds the frozen goal towers (the language tower,
and CLIP's image tower for CLIP image goals), the dataset's mean and std of each goal state (the goal
states arrive raw, so they are standardised here, as LeRobot's normaliser standardises observations),
the cache of sentence embeddings (the tower never changes) and, during training, the play-goal
sampler that fills goal frames from the dataset (`lerobot_mdt.goals`). A frozen image tower's goal
embeddings come from a per-frame cache of its outputs (`lerobot_mdt.goal_cache`), built on first use
on the tower's device; goal images from the env (acting) still go through the tower.
"""

from __future__ import annotations

import torch
from lerobot.utils.constants import OBS_ENV_STATE, OBS_LANGUAGE_ATTENTION_MASK, OBS_LANGUAGE_TOKENS, OBS_STATE
from torch import Tensor, nn

from .batch_inputs import (
    GOAL_ENV_STATE,
    GOAL_IMAGE,
    GOAL_IMAGE_EMBEDDING,
    GOAL_STATE,
    GOAL_WINDOW_END,
    TASK,
    goal_key,
    language_mask,
    module_name,
    prepare_image,
    static_camera_key,
)
from .configuration_mdt import MDTConfig
from .encoders import ClipImageTower, ClipTextTower, SentenceTower
from .goal_cache import GoalEmbeddingCache
from .goals import PlayGoals
from .model_mdt import MDTModel


class GoalConditioning(nn.Module):
    """Frozen goal towers, goal-state statistics, the sentence cache and play goals of one MDT policy."""

    def __init__(
        self,
        config: MDTConfig,
        clip_pretrained: str | None,
        dataset_stats: dict | None = None,
        dataset_meta=None,
    ):
        super().__init__()
        self.config = config
        self.camera_keys = config.used_camera_keys
        self.state_keys = [k for k in (OBS_STATE, OBS_ENV_STATE) if k in config.input_features]
        self.language_tower = (
            ClipTextTower(config.clip_text_model, clip_pretrained)
            if config.language_encoder == "clip"
            else SentenceTower(config.sentence_encoder_path)
        )
        self.goal_image_tower = (
            ClipImageTower(config.clip_goal_image_model, clip_pretrained)
            if config.goal_image_encoder == "clip"
            else None
        )
        for name, value in self.goal_state_stats(dataset_stats).items():
            self.register_buffer(name, value)
        self.dataset_meta = dataset_meta
        self.play_goals = self._play_goals(dataset_meta) if dataset_meta is not None else None
        self._goal_embeddings: GoalEmbeddingCache | None = None
        self._text_cache: dict[str, Tensor] = {}

    @property
    def goal_frame_dim(self) -> int | None:
        """The width of a goal frame's input to `MDTModel.image_goal_token` (None: a raw image)."""
        if self.config.goal_image_encoder == "clip":
            return self.goal_image_tower.embed_dim
        if self.config.goal_image_encoder == "state":
            return sum(self.config.input_features[k].shape[0] for k in self.state_keys)
        return None

    def goal_state_stats(self, dataset_stats: dict | None, required: bool = True) -> dict[str, Tensor]:
        """The buffers that standardise each goal state: the dataset's mean and std of that state (zeros
        and ones where the stats lack a key, or nothing for that key when not `required`)."""
        buffers = {}
        for key in self.state_keys:
            stats = (dataset_stats or {}).get(key)
            if stats is None and not required:
                continue
            stats = stats or {}
            dim = self.config.input_features[key].shape[0]
            # Copies: a buffer that shared memory with the dataset's stats would write into them on loading.
            mean = torch.as_tensor(stats.get("mean", torch.zeros(dim)), dtype=torch.float32).reshape(dim).clone()
            std = torch.as_tensor(stats.get("std", torch.ones(dim)), dtype=torch.float32).reshape(dim).clone()
            buffers[f"goal_mean_{module_name(key)}"] = mean
            buffers[f"goal_std_{module_name(key)}"] = std
        return buffers

    def use_dataset_stats(self, dataset_stats: dict) -> None:
        """Standardise goal states with these stats from now on (fine-tuning on another dataset)."""
        for name, value in self.goal_state_stats(dataset_stats, required=False).items():
            getattr(self, name).copy_(value)

    def _play_goals(self, dataset_meta) -> PlayGoals:
        c = self.config
        return PlayGoals(
            dataset_meta,
            state_keys=self.state_keys if c.goal_image_encoder == "state" else [],
            # Raw goal images for the trained ResNet; a frozen tower's embeddings come from the cache.
            image_key=static_camera_key(self.camera_keys) if c.goal_image_encoder == "resnet18" else None,
            sampling=c.goal_sampling,
            p=c.goal_geometric_p,
            min_window=c.goal_min_window,
            max_window=c.goal_max_window,
            action_offset=c.goal_action_offset,
        )

    def add_play_goals(self, batch: dict, has_language: Tensor) -> dict:
        """Training batches carry no goals: sample each sample's goal frame from the dataset (a
        language-only policy reads none)."""
        if (
            self.play_goals is None
            or "index" not in batch
            or self.has_goal_frame(batch)
            or self.config.goal_modalities == "language_only"
        ):
            return batch
        device = batch["index"].device
        index = self.play_goals.goal_index(batch["index"], has_language, window_end=batch.get(GOAL_WINDOW_END))
        batch = dict(batch)
        for key, value in self.play_goals.goals(index, device).items():
            batch[GOAL_IMAGE if key in self.camera_keys else goal_key(key)] = value
        if self.goal_image_tower is not None:
            batch[GOAL_IMAGE_EMBEDDING] = self.goal_embeddings()[index].to(device).float()
        return batch

    def goal_embeddings(self) -> GoalEmbeddingCache:
        """The frozen image tower's embedding of every static frame of the training dataset, loaded or
        built on first use (by then LeRobot has moved the tower to its device)."""
        if self._goal_embeddings is None:
            self._goal_embeddings = GoalEmbeddingCache(
                self.dataset_meta,
                static_camera_key(self.camera_keys),
                self.goal_image_tower,
                self.config.clip_goal_image_model,
            )
        return self._goal_embeddings

    def has_goal_frame(self, batch: dict) -> bool:
        """Whether the batch carries the goal frame this policy reads (its goal image, its embedding, or
        goal states)."""
        if self.config.goal_image_encoder == "state":
            return any(goal_key(k) in batch for k in self.state_keys)
        return GOAL_IMAGE in batch or (self.goal_image_tower is not None and GOAL_IMAGE_EMBEDDING in batch)

    def goal_frame_input(self, batch: dict, augment: bool) -> Tensor:
        """What MDTModel.image_goal_token takes: a frozen CLIP embedding (the cached one in training), a raw
        image, or standardised goal states."""
        if self.config.goal_image_encoder == "state":
            parts = []
            for key in self.state_keys:
                if goal_key(key) not in batch:
                    raise ValueError(
                        f"state goals need {goal_key(key)!r} in the batch (the raw {key} of the goal frame)"
                    )
                name = module_name(key)
                mean, std = getattr(self, f"goal_mean_{name}"), getattr(self, f"goal_std_{name}")
                parts.append((batch[goal_key(key)] - mean) / std.clamp_min(1e-6))
            return torch.cat(parts, dim=-1)
        if self.goal_image_tower is not None and GOAL_IMAGE_EMBEDDING in batch:
            return batch[GOAL_IMAGE_EMBEDDING]
        goal = batch[GOAL_IMAGE]
        if self.goal_image_tower is not None:
            with torch.no_grad():
                return self.goal_image_tower(goal)
        return prepare_image(goal, static_camera_key(self.camera_keys), self.config, augment and self.training)

    def text_embeddings(self, batch: dict, rows: Tensor) -> Tensor:
        """Frozen text embeddings of the given rows, cached per sentence."""
        tasks = [batch[TASK][i] for i in rows.tolist()]
        missing = sorted({t for t in tasks if t not in self._text_cache})
        if missing:
            if OBS_LANGUAGE_TOKENS not in batch:
                raise ValueError(
                    f"language goals need {OBS_LANGUAGE_TOKENS!r}: run the batch through MDT's preprocessor "
                    "(make_mdt_pre_post_processors), which tokenizes 'task'"
                )
            first_row = {t: int(rows[tasks.index(t)]) for t in missing}
            index = torch.tensor([first_row[t] for t in missing], device=batch[OBS_LANGUAGE_TOKENS].device)
            with torch.no_grad():
                embeddings = self.language_tower(
                    batch[OBS_LANGUAGE_TOKENS][index], batch[OBS_LANGUAGE_ATTENTION_MASK][index]
                )
            self._text_cache.update(zip(missing, embeddings.float(), strict=True))
        return torch.stack([self._text_cache[t] for t in tasks]).to(batch[OBS_LANGUAGE_TOKENS].device)

    def clear_text_cache(self) -> None:
        """Forget the cached sentence embeddings (a benchmark that times the language tower clears them)."""
        self._text_cache.clear()

    def goal_tokens(self, model: MDTModel, batch: dict, batch_size: int) -> Tensor:
        """Per-sample goal token for acting: language where 'task' is non-empty, else the goal frame."""
        any_input = next(v for v in batch.values() if isinstance(v, Tensor))
        has_language = language_mask(batch, batch_size, any_input.device)
        if not has_language.all() and not self.has_goal_frame(batch) and GOAL_IMAGE in batch:
            raise ValueError(
                "this MDT policy takes goal states (goal_image_encoder='state'), not the goal image in the "
                "batch: evaluate it with language goals (--env.goal_type=language or train_language)"
            )
        if not has_language.all() and not self.has_goal_frame(batch):
            raise ValueError(
                "MDT needs a goal for every sample: a non-empty 'task' string or a goal image "
                f"({GOAL_IMAGE!r}) / goal state ({GOAL_STATE!r}, {GOAL_ENV_STATE!r})"
            )
        tokens = None
        if not has_language.all():
            tokens = model.image_goal_token(self.goal_frame_input(batch, augment=False))
        if has_language.any():
            idx = has_language.nonzero(as_tuple=True)[0]
            language = model.language_goal_token(self.text_embeddings(batch, idx))
            tokens = language if tokens is None else tokens.index_copy(0, idx, language)
        return tokens
