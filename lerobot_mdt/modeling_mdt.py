"""Multimodal Diffusion Transformer (Reuss and Lioutikov, RSS 2024) as a LeRobot policy.

An encoder (non-causal transformer) fuses a goal token (language instruction or goal frame, through
frozen encoders) with observation tokens (one per camera or state vector); a causal decoder denoises
a chunk of actions with EDM, cross-attending to every encoder token. On samples that carry both goal
modalities, a symmetric InfoNCE aligns the encoder's goal-aware token under the two goals.

The pieces: `MDTModel` (model_mdt.py) is the trained network, `ObservationInputs`
(observations.py) reads the cameras and states, `GoalConditioning` (goal_conditioning.py) makes the
goal tokens, `EDMDenoiser` (denoiser.py) is EDM's preconditioning, loss and sampler, `MDTObjective`
(objective.py) is the training loss, and `batch_inputs` checks the batch. Goals arrive in the batch:
a sample's `task` string when non-empty, else its goal frame, which `lerobot_mdt.goals` samples from
the dataset during training.
"""

from __future__ import annotations

import copy
import logging
import sys

import torch
from lerobot.policies.pretrained import PreTrainedPolicy
from torch import Tensor

from .acting import RolloutQueues
from .batch_inputs import batch_rows, select_rows
from .configuration_mdt import MDTConfig
from .denoiser import EDMDenoiser
from .edm import NoiseSampler
from .ema import ema_decay, refuse_trainer_ema, update_ema
from .goal_conditioning import GoalConditioning
from .model_mdt import MDTModel, count_parameters
from .objective import MDTObjective
from .observations import ObservationInputs
from .transformer import attention_kernels

# Where a checkpoint saved before the goal conditioning and the observation inputs became modules of
# their own kept their weights: at the policy's top level.
LEGACY_OWNERS = {
    "language_tower.": "goals",
    "goal_image_tower.": "goals",
    "goal_mean_": "goals",
    "goal_std_": "goals",
    "vision_tower.": "observations",
}


def rename_legacy_keys(state_dict: dict, prefix: str) -> None:
    """Move a former checkpoint's top-level goal towers, goal-state statistics and vision tower under
    the modules that own them now (in place; a load_state_dict hook)."""
    for key in list(state_dict):
        local = key[len(prefix) :]
        owner = next((o for start, o in LEGACY_OWNERS.items() if local.startswith(start)), None)
        if key.startswith(prefix) and owner is not None:
            state_dict[f"{prefix}{owner}.{local}"] = state_dict.pop(key)


class MDTPolicy(PreTrainedPolicy):
    """LeRobot's policy interface for MDT: training (`forward`) and acting (`select_action`) with the
    network `MDTModel`, its EMA copy, the frozen vision tower, the goal conditioning and EDM."""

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
        if config.use_ema:
            refuse_trainer_ema(sys.argv[1:])  # lerobot-train's --ema.* reaches no policy: read its flags
        self.config = config
        clip_pretrained = config.clip_pretrained if load_frozen_weights else None
        self.observations = ObservationInputs(config, clip_pretrained, load_frozen_weights)
        self.camera_keys, self.state_keys = self.observations.camera_keys, self.observations.state_keys
        self.goals = GoalConditioning(config, clip_pretrained, dataset_stats, dataset_meta)
        self.model = MDTModel(
            config,
            camera_dims=self.observations.camera_dims,
            state_dims=self.observations.state_dims,
            language_dim=self.goals.language_tower.embed_dim,
            image_goal_dim=self.goals.goal_frame_dim,
            action_dim=config.action_feature.shape[0],
        )
        self.ema_model = copy.deepcopy(self.model).requires_grad_(False) if config.use_ema else None
        self.register_buffer("ema_updates", torch.zeros((), dtype=torch.long))
        self.denoiser = EDMDenoiser(config)
        self.objective = MDTObjective(config, self.model, self.observations, self.goals, self.denoiser)
        self._register_load_state_dict_pre_hook(lambda state, prefix, *_: rename_legacy_keys(state, prefix))
        if config.compile_model:
            # The policy calls the transformer stacks, not MDTModel.forward: compile those.
            self.model.encoder.compile()
            self.model.decoder.compile()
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
        if kwargs.get("dataset_stats"):
            policy.goals.use_dataset_stats(kwargs["dataset_stats"])
        return policy

    def trainable_parameter_count(self) -> int:
        return count_parameters(self.model, True)

    def frozen_parameter_count(self) -> int:
        towers = (self.observations.vision_tower, self.goals.language_tower, self.goals.goal_image_tower)
        return sum(count_parameters(m, False) for m in towers if m is not None)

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
        self._rollouts = RolloutQueues(self.config.n_action_steps)

    def update(self) -> None:
        """Called by lerobot-train after every applied optimiser update: move the EMA toward the weights
        (MDT's own EMA, not lerobot-train's --ema.*: docs/mdt.md, "EMA")."""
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
        """The next action of every env in the batch, each env with its own queue, goal and noise
        (`RolloutQueues`): an env replans every n_action_steps, and at once when its goal (instruction,
        goal image or goal state) changes, as CALVIN resets the policy at every subtask. Each env plans
        alone: a batched matmul rounds differently from a batch of one, and in closed loop that
        rounding grows, so planning together would make a chain's rollout depend on its batch."""
        batch_size, device = batch_rows(batch)
        for row in self._rollouts.rows_to_plan(batch, batch_size):
            mask = torch.zeros(batch_size, dtype=torch.bool, device=device)
            mask[row] = True
            env_batch = select_rows(batch, mask) if batch_size > 1 else batch
            chunk = self.predict_action_chunk(env_batch, noise_sampler=self._rollouts.noise_sampler([row], device))
            self._rollouts.fill([row], chunk[:, : self.config.n_action_steps])
        return self._rollouts.pop()

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict[str, Tensor], noise_sampler: NoiseSampler | None = None) -> Tensor:
        """(B, chunk_size, action_dim), with the denoising noise from noise_sampler (else torch's generator).
        Noise-independent work (towers, observation and goal tokens, and with AdaLN the whole encoder, the
        decoder's cross-attention keys and values and the modulations of the schedule's sigmas) runs once
        per chunk, not once per denoising step."""
        with attention_kernels(self.config.attention_backend):
            return self._predict_action_chunk(batch, noise_sampler)

    def _predict_action_chunk(self, batch: dict[str, Tensor], noise_sampler: NoiseSampler | None) -> Tensor:
        model = self.acting_model()
        obs_tokens = model.observation_tokens(*self.observations(batch, augment=False))
        goal_token = self.goals.goal_tokens(model, batch, obs_tokens.shape[0])
        sigmas = self.denoiser.sampling_sigmas(obs_tokens.device)
        cache = None
        if not model.sigma_token:
            cache = model.denoising_cache(model.context(goal_token, obs_tokens, None), sigmas)

        def network(x_in: Tensor, c_noise: Tensor, sigma: Tensor) -> Tensor:
            context = None if cache is not None else model.context(goal_token, obs_tokens, c_noise)
            return model.denoiser_output(x_in, c_noise, sigma, context, cache)

        shape = (obs_tokens.shape[0], self.config.chunk_size, self.config.action_feature.shape[0])
        return self.denoiser.sample(network, shape, sigmas, noise_sampler)

    def forward(self, batch: dict[str, Tensor], reduction: str = "mean") -> tuple[Tensor, dict]:
        """Score matching with each sample's goals, and their alignment (`MDTObjective`)."""
        with attention_kernels(self.config.attention_backend):
            return self.objective(batch, reduction)
