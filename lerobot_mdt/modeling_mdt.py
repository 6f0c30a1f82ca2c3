"""Multimodal Diffusion Transformer (Reuss and Lioutikov, RSS 2024) as a LeRobot policy.

An encoder (non-causal transformer) fuses a goal token (language instruction or goal image,
both through frozen encoders) with observation tokens (one per camera or state vector); a causal
decoder denoises a chunk of actions with EDM, cross-attending to every encoder token. On samples
that carry both goal modalities, a symmetric InfoNCE aligns the encoder's goal-aware token under
the two goals.

Goals arrive in the batch: a sample's `task` string when non-empty, else a goal image
(`goal.image`, the static camera at a future frame) or a goal state (`goal.state`,
`goal.environment_state`, raw, i.e. not normalised). `lerobot_mdt.goals` fills these keys from
the dataset during training.
"""

from __future__ import annotations

import copy
import logging
from collections import deque

import torch
from lerobot.policies.pretrained import PreTrainedPolicy
from lerobot.utils.constants import ACTION, OBS_ENV_STATE, OBS_LANGUAGE_ATTENTION_MASK, OBS_LANGUAGE_TOKENS, OBS_STATE
from torch import Tensor

from .batch_inputs import (
    GOAL_ENV_STATE,
    GOAL_IMAGE,
    GOAL_STATE,
    TASK,
    checked_image,
    checked_state,
    goal_key,
    language_mask,
    module_name,
    prepare_image,
    same_goal,
    select_rows,
    static_camera_key,
)
from .configuration_mdt import MDTConfig
from .contrastive import symmetric_info_nce
from .edm import (
    edm_denoised,
    edm_training_target,
    get_sampler,
    get_schedule,
    sample_truncated_log_logistic,
)
from .ema import ema_decay, update_ema
from .encoders import (
    ClipImageTower,
    ClipTextTower,
    FrozenEncoder,
    SentenceTower,
    VoltronTower,
)
from .goals import PlayGoals
from .model_mdt import MDTModel, count_parameters


class MDTPolicy(PreTrainedPolicy):
    """LeRobot's policy interface for MDT: the frozen towers, the EMA copy, training (`forward`) and
    acting (`select_action`). One class, as LeRobot's in-tree policies are, so it is longer than
    our other classes; the network is `MDTModel` and the batch checks live in `batch_inputs`."""

    config_class = MDTConfig
    name = "mdt"

    def __init__(
        self,
        config: MDTConfig,
        dataset_stats: dict | None = None,
        dataset_meta=None,
        *,
        load_frozen_weights: bool = True,
        **kwargs,
    ):
        """load_frozen_weights=False builds the frozen towers' architectures only (no CLIP download, no
        Voltron file): `from_pretrained` fills them from the checkpoint, which stores them."""
        if not isinstance(config, MDTConfig):
            raise TypeError(
                f"MDTPolicy needs an MDTConfig, got a {type(config).__name__} (policy type "
                f"{getattr(config, 'type', '?')!r}): this checkpoint belongs to another policy"
            )
        super().__init__(config)
        config.validate_features()
        self.config = config
        self.camera_keys = config.used_camera_keys
        self.state_keys = [
            key
            for key, used in ((OBS_STATE, config.use_state), (OBS_ENV_STATE, config.use_env_state))
            if used and key in config.input_features
        ]
        self.goal_state_keys = [k for k in (OBS_STATE, OBS_ENV_STATE) if k in config.input_features]
        action_dim = config.action_feature.shape[0]

        clip_pretrained = config.clip_pretrained if load_frozen_weights else None
        self.vision_tower = self._build_vision_tower(config, clip_pretrained, load_frozen_weights)
        tower_dim = None if self.vision_tower is None else self.vision_tower.embed_dim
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
        if config.goal_image_encoder == "clip":
            image_goal_dim = self.goal_image_tower.embed_dim
        elif config.goal_image_encoder == "state":
            image_goal_dim = sum(config.input_features[k].shape[0] for k in self.goal_state_keys)
        else:
            image_goal_dim = None
        self.model = MDTModel(
            config,
            camera_dims={key: tower_dim for key in self.camera_keys},
            state_dims={key: config.input_features[key].shape[0] for key in self.state_keys},
            language_dim=self.language_tower.embed_dim,
            image_goal_dim=image_goal_dim,
            action_dim=action_dim,
        )
        self.ema_model = copy.deepcopy(self.model).requires_grad_(False) if config.use_ema else None
        self.register_buffer("ema_updates", torch.zeros((), dtype=torch.long))
        for name, value in self._goal_state_stats(dataset_stats).items():
            self.register_buffer(name, value)
        self.play_goals = self._play_goals(dataset_meta) if dataset_meta is not None else None
        if config.compile_model:
            self.model.compile()
        self._text_cache: dict[str, Tensor] = {}
        logging.info(
            "MDT (preset %s): %s trainable parameters, %s frozen%s",
            config.preset,
            f"{count_parameters(self.model, True):,}",
            f"{self.frozen_parameter_count():,}",
            " (+ an EMA copy of the trainable ones)" if config.use_ema else "",
        )
        self.reset()

    @classmethod
    def from_pretrained(cls, pretrained_name_or_path, *, config: MDTConfig | None = None, **kwargs) -> MDTPolicy:
        """Load a checkpoint from its own files: the frozen towers' weights come from the checkpoint, so
        neither `voltron_path` nor a CLIP download is needed where it loads. Given the `dataset_stats` of
        the dataset about to be trained on (fine-tuning), the goal states are standardised with those,
        as LeRobot's normaliser then standardises the observations."""
        policy = super().from_pretrained(pretrained_name_or_path, config=config, load_frozen_weights=False, **kwargs)
        stats = kwargs.get("dataset_stats")
        if stats:
            for name, value in policy._goal_state_stats(stats, required=False).items():
                getattr(policy, name).copy_(value)
        return policy

    @staticmethod
    def _build_vision_tower(config: MDTConfig, clip_pretrained: str | None, load_voltron: bool) -> FrozenEncoder | None:
        """One frozen tower shared by all cameras (frozen copies per camera would be identical)."""
        if config.vision_encoder == "voltron":
            checkpoint = config.voltron_path if load_voltron else None
            return VoltronTower(checkpoint, config.static_image_size, config.voltron_dim)
        if config.vision_encoder == "clip":
            return ClipImageTower(config.clip_vision_model, clip_pretrained)
        return None

    def _play_goals(self, dataset_meta) -> PlayGoals:
        image_key = None
        if self.config.goal_image_encoder != "state":
            image_key = static_camera_key(self.camera_keys)
        c = self.config
        return PlayGoals(
            dataset_meta,
            state_keys=self.goal_state_keys if c.goal_image_encoder == "state" else [],
            image_key=image_key,
            sampling=c.goal_sampling,
            p=c.goal_geometric_p,
            min_window=c.goal_min_window,
            max_window=c.goal_max_window,
            action_offset=c.goal_action_offset,
        )

    def _add_play_goals(self, batch: dict, has_language: Tensor) -> dict:
        """Training batches carry no goals: sample each sample's goal frame from the dataset."""
        if self.play_goals is None or "index" not in batch or self._has_image_goal(batch):
            return batch
        index = self.play_goals.goal_index(batch["index"], has_language)
        goals = self.play_goals.goals(index, batch["index"].device)
        batch = dict(batch)
        for key, value in goals.items():
            batch[GOAL_IMAGE if key in self.camera_keys else goal_key(key)] = value
        return batch

    def _goal_state_stats(self, dataset_stats: dict | None, required: bool = True) -> dict[str, Tensor]:
        """Goal states are sampled raw from the dataset, so the policy standardises them itself with
        the dataset's mean and std of that state (buffers; zeros and ones where the stats lack a key,
        or nothing for that key when not `required`)."""
        buffers = {}
        for key in self.goal_state_keys:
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

    def trainable_parameter_count(self) -> int:
        return count_parameters(self.model, True)

    def frozen_parameter_count(self) -> int:
        return sum(
            count_parameters(m, False)
            for m in (self.vision_tower, self.language_tower, self.goal_image_tower)
            if m is not None
        )

    # LeRobot interface ---------------------------------------------------------------------------

    def get_optim_params(self) -> list[dict]:
        transformer = [p for m in (self.model.encoder, self.model.decoder) for p in m.parameters()]
        transformer_ids = {id(p) for p in transformer}
        other = [p for p in self.model.parameters() if p.requires_grad and id(p) not in transformer_ids]
        return [
            {"params": transformer, "weight_decay": self.config.transformer_weight_decay},
            {"params": other, "weight_decay": self.config.other_weight_decay},
        ]

    def reset(self) -> None:
        self._action_queue: deque[Tensor] = deque(maxlen=self.config.n_action_steps)
        self._queued_goal: tuple[list[str] | None, list[Tensor]] | None = None

    def update(self) -> None:
        """Called by lerobot-train after every optimiser step: move the EMA toward the weights."""
        if self.ema_model is None:
            return
        update_ema(
            self.ema_model,
            self.model,
            ema_decay(int(self.ema_updates), self.config.ema_power, self.config.ema_max_decay),
        )
        self.ema_updates += 1

    def acting_model(self) -> MDTModel:
        """The EMA weights in eval mode (docs/mdt.md: evaluation uses EMA), the live weights otherwise."""
        if self.ema_model is not None and not self.training:
            return self.ema_model
        return self.model

    @torch.no_grad()
    def select_action(self, batch: dict[str, Tensor]) -> Tensor:
        """Replan every n_action_steps from a queue; a new goal (instruction, goal image or goal
        state) drops the queued actions, as CALVIN resets the policy at every subtask."""
        goal = (
            list(batch[TASK]) if TASK in batch else None,
            [batch[key] for key in (GOAL_IMAGE, GOAL_STATE, GOAL_ENV_STATE) if key in batch],
        )
        if not same_goal(goal, self._queued_goal):
            self._action_queue.clear()
            self._queued_goal = (goal[0], [tensor.clone() for tensor in goal[1]])  # kept past this batch
        if not self._action_queue:
            chunk = self.predict_action_chunk(batch)[:, : self.config.n_action_steps]
            self._action_queue.extend(chunk.transpose(0, 1))
        return self._action_queue.popleft().clone()

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict[str, Tensor]) -> Tensor:
        """(B, chunk_size, action_dim). Noise-independent work (towers, observation and goal tokens,
        and with AdaLN the whole encoder, the decoder's cross-attention keys and values and the
        modulations of the schedule's sigmas) runs once per chunk, not once per denoising step."""
        model = self.acting_model()
        cameras, states = self._observation_inputs(batch, augment=False)
        obs_tokens = model.observation_tokens(cameras, states)
        goal_token = self._goal_tokens(model, batch)
        config = self.config
        sigmas = self.inference_sigmas(obs_tokens.device)
        cache = None
        if not model.sigma_token:
            cache = model.denoising_cache(model.context(goal_token, obs_tokens, None), sigmas)

        def denoise(x: Tensor, sigma: Tensor) -> Tensor:
            context = None if cache is not None else model.context(goal_token, obs_tokens, sigma)
            return edm_denoised(x, model.denoiser_output(x, sigma, context, cache), sigma, config.sigma_data)

        return self.sample_chunk(denoise, obs_tokens.shape[0], sigmas)

    def sample_chunk(self, denoise, batch_size: int, sigmas: Tensor) -> Tensor:
        """(batch_size, chunk_size, action_dim) drawn from noise at sigma_max by the configured
        sampler over `sigmas` with `denoise(x, sigma)`."""
        c = self.config
        x = torch.randn(batch_size, c.chunk_size, c.action_feature.shape[0], device=sigmas.device) * c.sigma_max
        options = {"eta": c.ancestral_eta} if c.sampler == "euler_ancestral" else {}
        return get_sampler(c.sampler)(denoise, x, sigmas, **options)

    def inference_sigmas(self, device: torch.device | None = None) -> Tensor:
        """The sampling schedule: num_inference_steps noise levels from sigma_max down, then 0."""
        c = self.config
        options = {"rho": c.karras_rho} if c.noise_schedule == "karras" else {}
        return get_schedule(c.noise_schedule)(c.num_inference_steps, c.sigma_min, c.sigma_max, device=device, **options)

    def forward(self, batch: dict[str, Tensor], reduction: str = "mean") -> tuple[Tensor, dict]:
        """Score matching with each sample's goal: a future frame (goal image or state) for every
        sample and, on labelled samples, also the language goal; the two passes' mean losses are
        weighted 1 : language_loss_weight (1.0 mirrors the code's 50/50 language/image sub-batches).
        An InfoNCE aligns the labelled samples' goal-aware tokens under the two goals."""
        c = self.config
        actions = batch[ACTION]
        if not torch.isfinite(actions).all():
            raise ValueError("the batch's 'action' contains NaN or inf values")
        has_language = language_mask(batch, actions.shape[0], actions.device)
        if c.goal_modalities == "vision_only":
            has_language = torch.zeros_like(has_language)
        if c.goal_modalities == "language_only":
            if not has_language.any():
                return actions.new_zeros((), requires_grad=True), {"loss_score_matching": 0.0, "language_fraction": 0.0}
            batch, actions = select_rows(batch, has_language), actions[has_language]
            has_language = has_language[has_language]
        batch = self._add_play_goals(batch, has_language)
        use_image_goal = self._has_image_goal(batch) and c.goal_modalities != "language_only"
        if not use_image_goal and not has_language.all():
            raise ValueError(
                "every MDT training sample needs a goal: a non-empty 'task' or a goal image/state "
                f"({GOAL_IMAGE!r} or {GOAL_STATE!r}/{GOAL_ENV_STATE!r}); "
                f"{int((~has_language).sum())} samples have neither"
            )
        pad = batch.get(f"{ACTION}_is_pad")
        valid = torch.ones(actions.shape[:2], dtype=torch.bool, device=actions.device) if pad is None else ~pad
        cameras, states = self._observation_inputs(batch, augment=True)
        obs_tokens = self.model.observation_tokens(cameras, states)

        # Like the code's two sub-batches: the mean loss of the image-goal pass and the mean loss of
        # the language pass are averaged 1 : language_loss_weight, whatever the label density.
        # per_sample spreads that total over the samples so that its mean is the loss.
        per_sample = actions.new_zeros(actions.shape[0])
        passes: list[tuple[float, Tensor, Tensor]] = []
        info = {"language_fraction": has_language.float().mean().item()}
        image_aware = language_aware = None
        # One noise level per sample for both goal passes (as the code does): with the sigma token
        # the goal-aware tokens that the InfoNCE compares then see the same sigma.
        sigma = sample_truncated_log_logistic(
            (actions.shape[0],),
            c.train_noise_loc,
            c.train_noise_scale,
            c.train_sigma_min,
            c.train_sigma_max,
            device=actions.device,
            dtype=actions.dtype,
        )
        if use_image_goal:
            goal = self.model.image_goal_token(self._image_goal_input(batch, augment=True))
            rows = self._image_goal_rows(actions.shape[0], actions.device)
            image_loss, image_aware = self._score_matching(goal, obs_tokens, actions, sigma, valid, rows)
            passes.append(
                (1.0, torch.arange(actions.shape[0], device=actions.device) if rows is None else rows, image_loss)
            )
            info["loss_image_goal"] = image_loss.mean().item()
        idx = has_language.nonzero(as_tuple=True)[0]
        if len(idx):
            goal = self.model.language_goal_token(self._text_embeddings(batch, idx))
            language_loss, language_aware = self._score_matching(
                goal, obs_tokens[idx], actions[idx], sigma[idx], valid[idx]
            )
            passes.append((c.language_loss_weight, idx, language_loss))
            info["loss_language_goal"] = language_loss.mean().item()
        total_weight = sum(weight for weight, _, _ in passes)
        for weight, rows, losses in passes:
            per_sample = per_sample.index_add(0, rows, losses * (weight / total_weight) * (len(per_sample) / len(rows)))
        info["loss_score_matching"] = per_sample.mean().item()
        loss = per_sample if reduction == "none" else per_sample.mean()
        if c.use_goal_alignment and image_aware is not None and c.goal_modalities == "both":
            # Every rank takes part, labelled samples or not: the InfoNCE gathers across processes.
            language_aware = image_aware[:0] if language_aware is None else language_aware
            alignment = symmetric_info_nce(language_aware, image_aware[idx], self.model.logit_scale)
            loss = loss + c.alignment_weight * alignment
            info["loss_alignment"] = alignment.item()
        return loss, info

    # Pieces ----------------------------------------------------------------------------------

    def _image_goal_rows(self, batch_size: int, device: torch.device) -> Tensor | None:
        """The samples the image-goal pass denoises: all (None), or a random `image_goal_fraction` of them."""
        fraction = self.config.image_goal_fraction
        if fraction == 1.0:
            return None
        count = max(1, round(fraction * batch_size))
        return torch.randperm(batch_size, device=device)[:count].sort().values

    def _score_matching(
        self,
        goal_token: Tensor,
        obs_tokens: Tensor,
        actions: Tensor,
        sigma: Tensor,
        valid: Tensor,
        rows: Tensor | None = None,
    ) -> tuple[Tensor, Tensor]:
        """One goal pass at noise levels sigma (B,): the EDM loss of the samples `rows` (R,; None: all)
        and the goal-aware token of every sample (B, D). The encoder sees all B samples, the decoder R."""
        c = self.config
        x_noisy = actions + torch.randn_like(actions) * sigma.view(-1, 1, 1)
        context = self.model.context(goal_token, obs_tokens, sigma)
        aware = self.model.goal_aware_token(context) if c.use_goal_alignment else None
        if rows is not None:
            actions, x_noisy, sigma, valid, context = (t[rows] for t in (actions, x_noisy, sigma, valid, context))
        error = (
            self.model.denoiser_output(x_noisy, sigma, context)
            - edm_training_target(actions, x_noisy, sigma, c.sigma_data)
        ) ** 2
        mask = valid.unsqueeze(-1).to(error.dtype)
        per_sample = (error * mask).sum((1, 2)) / (mask.sum((1, 2)) * error.shape[-1]).clamp_min(1.0)
        return per_sample, aware

    def _observation_inputs(
        self, batch: dict[str, Tensor], augment: bool
    ) -> tuple[dict[str, Tensor], dict[str, Tensor]]:
        cameras = {}
        for key in self.camera_keys:
            images = checked_image(batch, key, self.config, self.camera_keys)
            images = prepare_image(images, key, self.config, augment and self.training)
            if self.vision_tower is not None:
                with torch.no_grad():
                    images = self.vision_tower(images)
                if images.ndim == 2:  # a CLIP embedding (B, E): one token per camera
                    images = images.unsqueeze(1)
            cameras[module_name(key)] = images
        states = {}
        for key in self.state_keys:
            states[module_name(key)] = checked_state(batch, key, self.config)
        return cameras, states

    def _has_image_goal(self, batch: dict) -> bool:
        if self.config.goal_image_encoder == "state":
            return any(goal_key(k) in batch for k in self.goal_state_keys)
        return GOAL_IMAGE in batch

    def _image_goal_input(self, batch: dict, augment: bool) -> Tensor:
        """What MDTModel.image_goal_token takes: a frozen CLIP embedding, a raw image, or a goal state."""
        if self.config.goal_image_encoder == "state":
            parts = []
            for key in self.goal_state_keys:
                if goal_key(key) not in batch:
                    raise ValueError(
                        f"state goals need {goal_key(key)!r} in the batch (the raw {key} of the goal frame)"
                    )
                name = module_name(key)
                mean, std = getattr(self, f"goal_mean_{name}"), getattr(self, f"goal_std_{name}")
                parts.append((batch[goal_key(key)] - mean) / std.clamp_min(1e-6))
            return torch.cat(parts, dim=-1)
        goal = batch[GOAL_IMAGE]
        if self.goal_image_tower is not None:
            with torch.no_grad():
                return self.goal_image_tower(goal)
        return prepare_image(goal, static_camera_key(self.camera_keys), self.config, augment and self.training)

    def _text_embeddings(self, batch: dict, rows: Tensor) -> Tensor:
        """Frozen text embeddings of the given rows, cached per sentence (the tower never changes)."""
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

    def _goal_tokens(self, model: MDTModel, batch: dict) -> Tensor:
        """Per-sample goal token for inference: language where 'task' is non-empty, else the goal image/state."""
        any_input = next(v for v in batch.values() if isinstance(v, Tensor))
        batch_size = batch[self.camera_keys[0]].shape[0] if self.camera_keys else batch[self.state_keys[0]].shape[0]
        has_language = language_mask(batch, batch_size, any_input.device)
        if not has_language.all() and not self._has_image_goal(batch) and GOAL_IMAGE in batch:
            raise ValueError(
                "this MDT policy takes goal states (goal_image_encoder='state'), not the goal image in the "
                "batch: evaluate it with language goals (--env.goal_type=language or train_language)"
            )
        if not has_language.all() and not self._has_image_goal(batch):
            raise ValueError(
                "MDT needs a goal for every sample: a non-empty 'task' string or a goal image "
                f"({GOAL_IMAGE!r}) / goal state ({GOAL_STATE!r}, {GOAL_ENV_STATE!r})"
            )
        tokens = None
        if not has_language.all():
            tokens = model.image_goal_token(self._image_goal_input(batch, augment=False))
        if has_language.any():
            idx = has_language.nonzero(as_tuple=True)[0]
            language = model.language_goal_token(self._text_embeddings(batch, idx))
            tokens = language if tokens is None else tokens.index_copy(0, idx, language)
        return tokens
