"""MDT's trained network as a pure nn.Module: observation and goal token heads, the encoder over
[goal, (sigma), observations], the causal action decoder and the goal-alignment head.
`MDTPolicy` (modeling_mdt.py) wraps it with the goal conditioning (goal_conditioning.py), the batch
handling and EDM (denoiser.py)."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor, nn

from .batch_inputs import module_name, static_camera_key
from .configuration_mdt import MDTConfig
from .edm import noise_conditioning
from .encoders import ResNetImageEncoder, StateTokenizer, TokenResampler, goal_projection
from .transformer import SigmaEmbedding, TransformerDecoder, TransformerEncoder, init_weights


def count_parameters(module: nn.Module, trainable: bool) -> int:
    return sum(p.numel() for p in module.parameters() if p.requires_grad == trainable)


@dataclass
class DenoisingCache:
    """What each denoising step of one chunk would recompute with AdaLN, where the context does not
    depend on sigma: the decoder's cross-attention keys and values of the context, and each block's
    AdaLN modulations at every noise level of the sampling schedule, computed in one batch."""

    memory_kv: list[tuple[Tensor, Tensor]]
    level_index: dict[float, int]  # a schedule sigma -> its row in `modulations`
    modulations: list[tuple[Tensor, ...]]  # per decoder block: six (levels, 1, dim)

    def modulations_at(self, sigma: Tensor) -> list[tuple[Tensor, ...]] | None:
        """The modulations for sigma (B,) if every element is one cached level, else None."""
        index = self.level_index.get(float(sigma[0]))
        if index is None or not bool((sigma == sigma[0]).all()):
            return None
        return [tuple(m[index : index + 1] for m in block) for block in self.modulations]


class MDTModel(nn.Module):
    """Everything of MDT that is trained: observation/goal token heads, encoder, decoder, alignment head."""

    def __init__(
        self,
        config: MDTConfig,
        camera_dims: dict[str, int | None],
        state_dims: dict[str, int],
        language_dim: int,
        image_goal_dim: int | None,
        action_dim: int,
    ):
        super().__init__()
        d = config.hidden_dim
        self.config = config
        static_key = static_camera_key(list(camera_dims))
        self.static_camera = None if static_key is None else module_name(static_key)

        self.camera_tokens = nn.ModuleDict()
        n_obs_tokens = 0
        # The goal-aware token aligned across goals: the static camera's first output token (the
        # code's choice), wherever the dataset lists that camera; without cameras the first state's.
        self.aligned_obs_token = 0
        for key, tower_dim in camera_dims.items():
            if key == static_key:
                self.aligned_obs_token = n_obs_tokens
            if config.vision_encoder == "resnet18":
                head, n = ResNetImageEncoder(d, config.resnet_group_size), 1
            elif config.vision_encoder == "voltron":
                head, n = TokenResampler(tower_dim, d, config.voltron_n_latents), config.voltron_n_latents
            else:
                head, n = nn.Linear(tower_dim, d), 1
            self.camera_tokens[module_name(key)] = head
            n_obs_tokens += n
        self.state_tokens = nn.ModuleDict({module_name(k): StateTokenizer(dim, d) for k, dim in state_dims.items()})
        n_obs_tokens += len(state_dims)
        self.n_obs_tokens = n_obs_tokens

        self.language_goal = goal_projection(language_dim, d, config.goal_projection)
        # A ResNet goal image goes through the static camera's own encoder (one token already).
        self.image_goal = goal_projection(image_goal_dim, d, config.goal_projection) if image_goal_dim else None

        self.sigma_embedding = SigmaEmbedding(d, hidden_mult=config.sigma_embedding_mult)
        self.sigma_token = config.sigma_conditioning == "token"
        self.n_context_tokens = 1 + int(self.sigma_token) + n_obs_tokens
        self.context_pos = nn.Parameter(torch.zeros(1, self.n_context_tokens, d))
        self.embed_dropout = nn.Dropout(config.embed_dropout)
        dropouts = dict(
            attn_dropout=config.attn_dropout, resid_dropout=config.resid_dropout, mlp_dropout=config.mlp_dropout
        )
        self.encoder = TransformerEncoder(d, config.n_encoder_layers, config.n_heads, **dropouts)
        self.action_in = nn.Linear(action_dim, d)
        self.action_pos = nn.Parameter(torch.zeros(1, config.chunk_size, d)) if config.action_positions else None
        self.decoder = TransformerDecoder(
            d,
            config.n_decoder_layers,
            config.n_heads,
            **dropouts,
            adaln=not self.sigma_token,
            causal_cross_attention=config.causal_cross_attention,
        )
        self.action_out = nn.Linear(d, action_dim)
        if config.use_goal_alignment:
            self.alignment_head = nn.Linear(d, config.alignment_projection_dim)
            self.logit_scale = nn.Parameter(torch.tensor(config.alignment_init_logit_scale))
        for module in (self.language_goal, self.image_goal, self.sigma_embedding, self.action_in, self.action_out):
            if module is not None:
                init_weights(module)
        for head in (*self.state_tokens.values(), *self.camera_tokens.values()):
            if not isinstance(head, ResNetImageEncoder):
                init_weights(head)
        nn.init.normal_(self.context_pos, std=0.02)
        if self.action_pos is not None:
            nn.init.normal_(self.action_pos, std=0.02)

    def observation_tokens(self, cameras: dict[str, Tensor], states: dict[str, Tensor]) -> Tensor:
        tokens = [self.camera_tokens[name](x) for name, x in cameras.items()]
        tokens += [self.state_tokens[name](x) for name, x in states.items()]
        return torch.cat(tokens, dim=1)

    def language_goal_token(self, embedding: Tensor) -> Tensor:
        return self.language_goal(embedding).unsqueeze(1)

    def image_goal_token(self, goal: Tensor) -> Tensor:
        """goal: a frozen goal-image embedding or a goal state (B, E), or a raw goal image (B, 3, H, W)."""
        if self.image_goal is None:
            return self.camera_tokens[self.static_camera](goal)
        return self.image_goal(goal).unsqueeze(1)

    def context(self, goal_token: Tensor, obs_tokens: Tensor, c_noise: Tensor | None) -> Tensor:
        """Encoder output over [goal, (sigma), observations]; the noise conditioning c_noise only in the
        paper's token variant."""
        parts = [goal_token]
        if self.sigma_token:
            parts.append(self.sigma_embedding(c_noise).unsqueeze(1))
        parts.append(obs_tokens)
        return self.encoder(self.embed_dropout(torch.cat(parts, dim=1) + self.context_pos))

    def goal_aware_token(self, context: Tensor) -> Tensor:
        """The encoder output at the aligned observation token, projected for the InfoNCE."""
        return self.alignment_head(context[:, 1 + int(self.sigma_token) + self.aligned_obs_token])

    def denoising_cache(self, context: Tensor, sigmas: Tensor) -> DenoisingCache:
        """The `DenoisingCache` of a chunk with this context (B, C, dim) and sampling schedule (S,)."""
        if self.sigma_token:
            raise ValueError("with sigma as an encoder token the context changes at every step: nothing to cache")
        levels = sigmas[sigmas > 0]
        return DenoisingCache(
            memory_kv=self.decoder.memory_key_values(context),
            level_index={level: i for i, level in enumerate(levels.tolist())},
            modulations=self.decoder.modulations(self.sigma_embedding(noise_conditioning(levels))),
        )

    def denoiser_output(
        self, x_in: Tensor, c_noise: Tensor, sigma: Tensor, context: Tensor | None, cache: DenoisingCache | None = None
    ) -> Tensor:
        """F(c_in x, c_noise): the network that EDM's preconditioning wraps (`EDMDenoiser`), given the
        scaled noisy chunk x_in and the noise conditioning; `sigma` (the raw levels) only finds the
        cached modulations of a sampling level. With `cache` (made from the context) the context may be None."""
        tokens = self.action_in(x_in)
        if self.action_pos is not None:
            tokens = tokens + self.action_pos[:, : x_in.shape[1]]
        tokens = self.embed_dropout(tokens)
        if cache is None:
            cond = None if self.sigma_token else self.sigma_embedding(c_noise)
            return self.action_out(self.decoder(tokens, context, cond))
        modulations = cache.modulations_at(sigma)
        if modulations is None:
            modulations = self.decoder.modulations(self.sigma_embedding(c_noise))
        return self.action_out(self.decoder(tokens, memory_kv=cache.memory_kv, modulations=modulations))
