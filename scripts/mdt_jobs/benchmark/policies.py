"""What the policies under test are fed, and MDT's builder: one observation (two cameras, state, scene
state) and one instruction, shared by all; the sizes of a quick and a full run. LeRobot's peers are
built in `peers.py`; `registry.POLICIES` names every builder.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import torch
import torch.nn.functional as F
from lerobot.configs import FeatureType, PolicyFeature
from torch import Tensor, nn

from lerobot_mdt import PRESETS, MDTConfig, MDTPolicy, make_mdt_pre_post_processors
from lerobot_mdt.batch_inputs import GOAL_ENV_STATE, GOAL_IMAGE, GOAL_STATE

STATIC = "observation.images.static"
GRIPPER = "observation.images.gripper"
STATE = "observation.state"
ENV_STATE = "observation.environment_state"
TASK_SENTENCE = "open the drawer"
STATE_DIM, ENV_STATE_DIM, ACTION_DIM = 15, 24, 7


@dataclass(frozen=True)
class Sizes:
    """Everything --quick shrinks."""

    static: int = 200  # CALVIN's static camera
    gripper: int = 84  # CALVIN's gripper camera
    mdt_overrides: dict = field(default_factory=dict)  # applied to every MDT preset
    diffusion_overrides: dict = field(default_factory=dict)
    mtdit_overrides: dict = field(default_factory=dict)
    clip_vision: dict = field(default_factory=dict)  # CLIPVisionConfig kwargs for multi_task_dit
    clip_text: dict = field(default_factory=dict)  # CLIPTextConfig kwargs
    matmul_n: int = 2048
    train_batch: int = 8
    train_repeats: int | None = None  # None: --repeats
    loader_batches: int = 20
    dataset_episodes: int = 8
    dataset_frames: int = 40
    env_steps: int = 300  # with cameras
    env_state_steps: int = 2000
    env_vector_steps: int = 100
    env_resets: int = 5


# openai/clip-vit-base-patch16 (the multi_task_dit default): ViT-B/16 vision, 12x512 text tower.
CLIP_B16_VISION = dict(
    hidden_size=768,
    intermediate_size=3072,
    num_hidden_layers=12,
    num_attention_heads=12,
    image_size=224,
    patch_size=16,
    projection_dim=512,
)
CLIP_B16_TEXT = dict(
    hidden_size=512,
    intermediate_size=2048,
    num_hidden_layers=12,
    num_attention_heads=8,
    max_position_embeddings=77,
    vocab_size=49408,
    projection_dim=512,
)

FULL = Sizes(clip_vision=CLIP_B16_VISION, clip_text=CLIP_B16_TEXT, mtdit_overrides={"image_resize_shape": (224, 224)})

# The smallest MDT of every preset (the preset still selects the variant): quick benchmarks and tests.
TINY_MDT = dict(
    hidden_dim=32,
    n_heads=4,
    n_encoder_layers=1,
    n_decoder_layers=1,
    alignment_projection_dim=16,
    clip_text_model="MDT-Tiny-CLIP",
    clip_goal_image_model="MDT-Tiny-CLIP",
    clip_vision_model="MDT-Tiny-CLIP",
    static_image_size=64,
    gripper_image_size=32,
)

QUICK = Sizes(
    static=64,
    gripper=32,
    mdt_overrides=TINY_MDT,
    diffusion_overrides=dict(
        down_dims=(16, 32), spatial_softmax_num_keypoints=4, diffusion_step_embed_dim=8, horizon=16, n_action_steps=8
    ),
    mtdit_overrides=dict(
        hidden_dim=32,
        num_layers=1,
        num_heads=2,
        timestep_embed_dim=16,
        image_resize_shape=(32, 32),
        image_crop_shape=(32, 32),
    ),
    clip_vision=dict(
        hidden_size=32,
        intermediate_size=64,
        num_hidden_layers=1,
        num_attention_heads=2,
        image_size=32,
        patch_size=16,
        projection_dim=32,
    ),
    clip_text=dict(
        hidden_size=32,
        intermediate_size=64,
        num_hidden_layers=1,
        num_attention_heads=2,
        max_position_embeddings=77,
        vocab_size=49408,
        projection_dim=32,
    ),
    matmul_n=256,
    train_batch=2,
    train_repeats=1,
    loader_batches=2,
    dataset_episodes=2,
    dataset_frames=20,
    env_steps=3,
    env_state_steps=3,
    env_vector_steps=2,
    env_resets=1,
)


def parameter_counts(module: nn.Module) -> dict:
    seen, trainable, frozen = set(), 0, 0
    for p in module.parameters():
        if id(p) in seen:
            continue
        seen.add(id(p))
        if p.requires_grad:
            trainable += p.numel()
        else:
            frozen += p.numel()
    return {"trainable": trainable, "frozen": frozen, "total": trainable + frozen}


def mdt_parameter_counts(policy) -> dict:
    """MDT's EMA copy is not a parameter of the network that acts; count the live model + frozen towers."""
    trainable, frozen = policy.trainable_parameter_count(), policy.frozen_parameter_count()
    return {"trainable": trainable, "frozen": frozen, "total": trainable + frozen}


def observation(sizes: Sizes, device: torch.device, batch_size: int = 1, seed: int = 0) -> dict[str, Tensor]:
    g = torch.Generator().manual_seed(seed)
    obs = {
        STATIC: torch.rand(batch_size, 3, sizes.static, sizes.static, generator=g),
        GRIPPER: torch.rand(batch_size, 3, sizes.gripper, sizes.gripper, generator=g),
        STATE: torch.randn(batch_size, STATE_DIM, generator=g),
        ENV_STATE: torch.randn(batch_size, ENV_STATE_DIM, generator=g),
    }
    return {k: v.to(device) for k, v in obs.items()}


def clip_tokens(texts: list[str], device: torch.device) -> tuple[Tensor, Tensor]:
    """CLIP BPE tokens (77) and attention mask, from open_clip's bundled vocabulary (offline)."""
    import open_clip

    tokens = open_clip.get_tokenizer("ViT-B-16")(texts, context_length=77)
    return tokens.to(device), (tokens != 0).to(device)


def peer_frame(obs: dict[str, Tensor], sizes: Sizes) -> dict[str, Tensor]:
    """The peers' view of one frame: both cameras at the static camera's size (they need one shape)."""
    gripper = F.interpolate(obs[GRIPPER], size=(sizes.static, sizes.static), mode="bilinear", align_corners=False)
    return {STATIC: obs[STATIC], GRIPPER: gripper, STATE: obs[STATE]}


@dataclass
class Bench:
    """One policy under test: how to predict a chunk, run select_action, and make a training batch.
    `family` is "mdt" or the LeRobot peer's type; `trains` is False for a variant that only changes
    inference (its network trains like its family's default one). `predict_chunk` needs one
    `select_action` since the last `reset` (a peer reads its observation history from there)."""

    name: str
    family: str
    variant: str
    policy: nn.Module
    predict_chunk: Callable[[], Tensor]
    select_action: Callable[[], Tensor]
    reset: Callable[[], None]
    n_action_steps: int
    chunk_size: int
    denoising_steps: int
    params: dict
    train_batch: Callable[[int], dict]
    trains: bool = True
    after_step: Callable[[], None] = lambda: None
    batch: dict | None = None  # the preprocessed inference batch (MDT)


def mdt_features(sizes: Sizes) -> tuple[dict, dict]:
    inputs = {
        STATE: PolicyFeature(FeatureType.STATE, (STATE_DIM,)),
        ENV_STATE: PolicyFeature(FeatureType.ENV, (ENV_STATE_DIM,)),
        STATIC: PolicyFeature(FeatureType.VISUAL, (3, sizes.static, sizes.static)),
        GRIPPER: PolicyFeature(FeatureType.VISUAL, (3, sizes.gripper, sizes.gripper)),
    }
    return inputs, {"action": PolicyFeature(FeatureType.ACTION, (ACTION_DIM,))}


def build_mdt(preset: str, sizes: Sizes, device: torch.device, **overrides):
    inputs, outputs = mdt_features(sizes)
    if PRESETS[preset]["vision_encoder"] == "none":  # a state preset: no cameras
        inputs = {k: v for k, v in inputs.items() if k in (STATE, ENV_STATE)}
    kwargs = dict(
        preset=preset,
        input_features=inputs,
        output_features=outputs,
        device=device.type,
        clip_pretrained="random",  # random frozen towers: the speed is the same, and nothing is downloaded
        voltron_path="random",
        num_inference_steps=10,
    )
    kwargs.update(sizes.mdt_overrides)
    kwargs.update(overrides)
    config = MDTConfig(**kwargs)
    policy = MDTPolicy(config).to(device).eval()
    pre, _ = make_mdt_pre_post_processors(config)
    return policy, pre


def mdt_bench(preset: str, sizes: Sizes, device: torch.device) -> Bench:
    policy, pre = build_mdt(preset, sizes, device)
    obs = observation(sizes, device)
    batch = pre({**{k: v.cpu() for k, v in obs.items()}, "task": TASK_SENTENCE})

    def predict_chunk():
        policy.goals.clear_text_cache()  # count the language tower in every chunk, like the peers do
        return policy.predict_action_chunk(batch)

    def train_batch(bs: int) -> dict:
        raw = {k: v.cpu() for k, v in observation(sizes, device, bs, seed=1).items()}
        g = torch.Generator().manual_seed(2)
        raw.update(
            {
                GOAL_STATE: torch.randn(bs, STATE_DIM, generator=g),
                GOAL_ENV_STATE: torch.randn(bs, ENV_STATE_DIM, generator=g),
                GOAL_IMAGE: torch.rand(bs, 3, sizes.static, sizes.static, generator=g),
                "action": torch.rand(bs, policy.config.chunk_size, ACTION_DIM, generator=g) * 2 - 1,
                "action_is_pad": torch.zeros(bs, policy.config.chunk_size, dtype=torch.bool),
                # Half the samples labelled: every sample gets the goal-image (state) pass, the labelled
                # ones also the language pass and the alignment loss, as in MDT's training.
                "task": [TASK_SENTENCE if i % 2 == 0 else "" for i in range(bs)],
            }
        )
        return pre(raw)

    return Bench(
        name=f"mdt_{preset}",
        family="mdt",
        variant=preset,
        policy=policy,
        predict_chunk=predict_chunk,
        select_action=lambda: policy.select_action(batch),
        reset=policy.reset,
        n_action_steps=policy.config.n_action_steps,
        chunk_size=policy.config.chunk_size,
        denoising_steps=policy.config.num_inference_steps,
        params=mdt_parameter_counts(policy),
        train_batch=train_batch,
        after_step=policy.update,
        batch=batch,
    )
