"""The policies under test and what they are fed: one observation (two cameras, state, scene
state) and one instruction, shared by all; one builder per policy in `POLICIES`.

Peers without the Hugging Face Hub: `diffusion` gets `pretrained_backbone_weights=None`;
`multi_task_dit` loads its CLIP towers with `CLIPVisionModel/CLIPTextModel.from_pretrained`, which
`random_clip_from_pretrained()` replaces, while the peer is built, by construction from a
`CLIPVisionConfig`/`CLIPTextConfig` of openai/clip-vit-base-patch16's sizes (random weights). Its
text tokens come from open_clip's bundled copy of the same CLIP BPE vocabulary. Both peers require
all cameras to have one shape, so they get the 84x84 gripper image upsampled to 200x200 (outside
the timed region); multi_task_dit also gets `image_resize_shape=(224, 224)` (its default 224 crop
does not fit a 200x200 image, and HF CLIP only takes its native 224 input).
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import partial

import torch
import torch.nn.functional as F
from lerobot.configs import FeatureType, PolicyFeature
from lerobot.utils.constants import OBS_IMAGES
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
        clip_pretrained=None,
        voltron_path=None,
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


def peer_features(sizes: Sizes) -> tuple[dict, dict]:
    camera = PolicyFeature(FeatureType.VISUAL, (3, sizes.static, sizes.static))
    inputs = {STATE: PolicyFeature(FeatureType.STATE, (STATE_DIM,)), STATIC: camera, GRIPPER: camera}
    return inputs, {"action": PolicyFeature(FeatureType.ACTION, (ACTION_DIM,))}


def ddim_kwargs(steps: int | None) -> dict:
    """None: the peer's default (100 DDPM steps); an int: that many DDIM steps."""
    return {} if steps is None else {"noise_scheduler_type": "DDIM", "num_inference_steps": steps}


@contextlib.contextmanager
def random_clip_from_pretrained(sizes: Sizes):
    """Make CLIPVisionModel/CLIPTextModel.from_pretrained build randomly initialised models of the
    configured sizes instead of downloading weights (the Hub is not reachable here)."""
    from transformers import CLIPTextConfig, CLIPTextModel, CLIPVisionConfig, CLIPVisionModel

    originals = CLIPVisionModel.from_pretrained, CLIPTextModel.from_pretrained
    CLIPVisionModel.from_pretrained = classmethod(lambda cls, *a, **k: cls(CLIPVisionConfig(**sizes.clip_vision)))
    CLIPTextModel.from_pretrained = classmethod(lambda cls, *a, **k: cls(CLIPTextConfig(**sizes.clip_text)))
    try:
        yield
    finally:
        CLIPVisionModel.from_pretrained, CLIPTextModel.from_pretrained = originals


def _peer_bench(
    family: str, steps: int | None, policy, config, frame: dict, predict_chunk, denoising_steps: int, sizes, device
) -> Bench:
    """What both peers share: select_action on one frame, training batches of n_obs_steps frames."""
    n_obs, horizon = config.n_obs_steps, config.horizon

    def train_batch(bs: int) -> dict:
        f = peer_frame(observation(sizes, device, bs, seed=1), sizes)
        g = torch.Generator().manual_seed(2)
        batch = {k: v.unsqueeze(1).expand(-1, n_obs, *v.shape[1:]).contiguous() for k, v in f.items()}
        batch["action"] = (torch.rand(bs, horizon, ACTION_DIM, generator=g) * 2 - 1).to(device)
        batch["action_is_pad"] = torch.zeros(bs, horizon, dtype=torch.bool, device=device)
        batch.update({k: v.expand(bs, -1) for k, v in frame.items() if k.startswith("observation.language")})
        return batch

    variant = "default" if steps is None else f"ddim{steps}"
    return Bench(
        name=f"{family}_{variant}",
        family=family,
        variant=variant,
        policy=policy,
        predict_chunk=predict_chunk,
        select_action=lambda: policy.select_action(dict(frame)),
        reset=policy.reset,
        n_action_steps=config.n_action_steps,
        chunk_size=horizon,
        denoising_steps=denoising_steps,
        params=parameter_counts(policy),
        train_batch=train_batch,
        trains=steps is None,
    )


def diffusion_bench(steps: int | None, sizes: Sizes, device: torch.device) -> Bench:
    from lerobot.policies.diffusion.configuration_diffusion import DiffusionConfig
    from lerobot.policies.diffusion.modeling_diffusion import DiffusionPolicy

    inputs, outputs = peer_features(sizes)
    config = DiffusionConfig(
        input_features=inputs,
        output_features=outputs,
        device=device.type,
        pretrained_backbone_weights=None,
        **sizes.diffusion_overrides,
        **ddim_kwargs(steps),
    )
    policy = DiffusionPolicy(config).to(device).eval()
    frame = peer_frame(observation(sizes, device), sizes)
    # Offline mode of predict_action_chunk: the n_obs_steps history given in the batch.
    stacked = {k: v.unsqueeze(1).expand(-1, config.n_obs_steps, *v.shape[1:]) for k, v in frame.items()}

    def predict_chunk():
        policy.reset()
        return policy.predict_action_chunk(stacked)

    return _peer_bench(
        "diffusion", steps, policy, config, frame, predict_chunk, policy.diffusion.num_inference_steps, sizes, device
    )


def multi_task_dit_bench(steps: int | None, sizes: Sizes, device: torch.device) -> Bench:
    from lerobot.policies.multi_task_dit.configuration_multi_task_dit import MultiTaskDiTConfig
    from lerobot.policies.multi_task_dit.modeling_multi_task_dit import MultiTaskDiTPolicy

    inputs, outputs = peer_features(sizes)
    config = MultiTaskDiTConfig(
        input_features=inputs,
        output_features=outputs,
        device=device.type,
        **sizes.mtdit_overrides,
        **ddim_kwargs(steps),
    )
    with random_clip_from_pretrained(sizes):
        policy = MultiTaskDiTPolicy(config).to(device).eval()
    frame = peer_frame(observation(sizes, device), sizes)
    tokens, mask = clip_tokens([TASK_SENTENCE], device)
    frame.update({"observation.language.tokens": tokens, "observation.language.attention_mask": mask})
    # predict_action_chunk reads the observation history from the policy's queues, which
    # select_action fills (Bench's contract); the batch names the stacked cameras it replaces.
    chunk_batch = {**frame, OBS_IMAGES: torch.stack([frame[k] for k in config.image_features], dim=-4)}

    def predict_chunk():
        return policy.predict_action_chunk(dict(chunk_batch))

    return _peer_bench(
        "multi_task_dit",
        steps,
        policy,
        config,
        frame,
        predict_chunk,
        policy.objective.num_inference_steps,
        sizes,
        device,
    )


POLICIES: dict[str, Callable[[Sizes, torch.device], Bench]] = {
    "mdt_paper_d": partial(mdt_bench, "paper_d"),
    "mdt_code_mdt": partial(mdt_bench, "code_mdt"),
    "mdt_code_mdtv": partial(mdt_bench, "code_mdtv"),
    "mdt_cpu": partial(mdt_bench, "cpu"),
    "diffusion_default": partial(diffusion_bench, None),
    "diffusion_ddim10": partial(diffusion_bench, 10),
    "multi_task_dit_default": partial(multi_task_dit_bench, None),
    "multi_task_dit_ddim10": partial(multi_task_dit_bench, 10),
}
