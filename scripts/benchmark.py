"""MDT, its LeRobot peers and the gym_calvin env, side by side in one run.

Measures, with random weights (no downloads) and batch 1 unless stated:
- inference: ms per action chunk and per executed action for MDT (presets paper_d, code_mdt, cpu;
  10 denoising steps) against LeRobot's `diffusion` (100 DDPM steps, and 10 DDIM steps) and
  `multi_task_dit` (100 DDPM steps, and 10 DDIM steps), with parameter counts and FLOPs per chunk;
- MDT with and without the reuse of noise-independent work across denoising steps, and the cost
  of one denoising step against the whole chunk;
- the machine's fp32 matmul FLOP/s (the physical limit MDT's achieved FLOP/s is compared with);
- training: samples/s of forward + backward + optimiser step at a fixed batch, and the rate of
  loading MDT batches (10-action chunks) from a generated play dataset;
- the env: gym_calvin steps/s with both cameras, the static camera only and state only, reset time,
  1 and 2 parallel envs (gymnasium AsyncVectorEnv).

Everything is timed as the median of `--repeats` runs after warm-up (torch.cuda.synchronize around
each on cuda). Ratios are computed inside the run. Output: <output-dir>/benchmark.json and
<output-dir>/benchmark.md.

Peers without the Hugging Face Hub: `diffusion` gets `pretrained_backbone_weights=None`;
`multi_task_dit` loads its CLIP towers with `CLIPVisionModel/CLIPTextModel.from_pretrained`, which
`random_clip_from_pretrained()` replaces, while the peer is built, by construction from a
`CLIPVisionConfig`/`CLIPTextConfig` of openai/clip-vit-base-patch16's sizes (random weights). Its
text tokens come from open_clip's bundled copy of the same CLIP BPE vocabulary.

Both peers require all cameras to have one shape, so they get the 84x84 gripper image upsampled
to 200x200 (outside the timed region); multi_task_dit also gets `image_resize_shape=(224, 224)`
(its default 224 crop does not fit a 200x200 image, and HF CLIP only takes its native 224 input).

Usage: python scripts/benchmark.py [--device cpu|cuda] [--repeats 5] [--output-dir DIR]
       [--skip-env] [--skip-training] [--quick]
"""

from __future__ import annotations

import argparse
import contextlib
import gc
import json
import os
import platform
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import Tensor, nn
from torch.utils.flop_counter import FlopCounterMode

STATIC = "observation.images.static"
GRIPPER = "observation.images.gripper"
STATE = "observation.state"
ENV_STATE = "observation.environment_state"
TASK_SENTENCE = "open the drawer"
STATE_DIM, ENV_STATE_DIM, ACTION_DIM = 15, 24, 7


# ------------------------------------------------------------------------------------------------
# Sizes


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

QUICK = Sizes(
    static=64,
    gripper=32,
    mdt_overrides=dict(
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
    ),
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


# ------------------------------------------------------------------------------------------------
# Timing helpers


def synchronize(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


# Wall-clock budget of one measurement: slow ones (e.g. 100-step peers on a CPU) get fewer repeats.
BUDGET_S = {"value": 60.0}


def time_ms(
    fn: Callable[[], object], device: torch.device, repeats: int, warmup: int = 1, estimate_s: float | None = None
) -> dict:
    """Median (and min, all samples) of fn's wall time in ms, after `warmup` untimed calls.

    The repeats are cut so that they fit BUDGET_S (judged from the last warm-up call, or
    `estimate_s`), but never below one.
    """
    for _ in range(warmup):
        synchronize(device)
        start = time.perf_counter()
        fn()
        synchronize(device)
        estimate_s = time.perf_counter() - start
    if estimate_s is not None:
        repeats = max(1, min(repeats, int(BUDGET_S["value"] / max(estimate_s, 1e-9))))
    samples = []
    for _ in range(repeats):
        synchronize(device)
        start = time.perf_counter()
        fn()
        synchronize(device)
        samples.append((time.perf_counter() - start) * 1e3)
    return {"median_ms": statistics.median(samples), "min_ms": min(samples), "samples_ms": samples, "repeats": repeats}


def count_flops(fn: Callable[[], object]) -> int:
    """FLOPs of one call as torch.utils.flop_counter counts them (matmuls, convs, attention)."""
    with FlopCounterMode(display=False) as counter:
        fn()
    return int(counter.get_total_flops())


def measure_matmul(device: torch.device, n: int, repeats: int) -> dict:
    """fp32 FLOP/s of an n x n matmul: the machine's practical peak for dense fp32 work."""
    a = torch.randn(n, n, device=device)
    b = torch.randn(n, n, device=device)
    t = time_ms(lambda: a @ b, device, max(repeats, 3), warmup=2)
    return {"n": n, "median_ms": t["median_ms"], "flops_per_s": 2 * n**3 / (t["median_ms"] / 1e3)}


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


# ------------------------------------------------------------------------------------------------
# Inputs: one observation (two cameras, state, scene state) and one instruction, shared by all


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


# ------------------------------------------------------------------------------------------------
# Policies


@dataclass
class Bench:
    """One policy under test: how to predict a chunk, run select_action, and make a training batch."""

    name: str
    policy: nn.Module
    predict_chunk: Callable[[], Tensor]
    select_action: Callable[[], Tensor]
    reset: Callable[[], None]
    n_action_steps: int
    chunk_size: int
    denoising_steps: int
    params: dict
    train_batch: Callable[[int], dict]
    after_step: Callable[[], None] = lambda: None
    batch: dict | None = None  # the preprocessed inference batch (MDT)


def mdt_features(sizes: Sizes):
    from lerobot.configs import FeatureType, PolicyFeature

    inputs = {
        STATE: PolicyFeature(FeatureType.STATE, (STATE_DIM,)),
        ENV_STATE: PolicyFeature(FeatureType.ENV, (ENV_STATE_DIM,)),
        STATIC: PolicyFeature(FeatureType.VISUAL, (3, sizes.static, sizes.static)),
        GRIPPER: PolicyFeature(FeatureType.VISUAL, (3, sizes.gripper, sizes.gripper)),
    }
    return inputs, {"action": PolicyFeature(FeatureType.ACTION, (ACTION_DIM,))}


def build_mdt(preset: str, sizes: Sizes, device: torch.device, **overrides):
    from lerobot_mdt import MDTConfig, MDTPolicy, make_mdt_pre_post_processors

    inputs, outputs = mdt_features(sizes)
    if preset == "cpu":  # the state preset: no cameras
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
    from lerobot_mdt.modeling_mdt import GOAL_ENV_STATE, GOAL_IMAGE, GOAL_STATE

    policy, pre = build_mdt(preset, sizes, device)
    obs = observation(sizes, device)
    batch = pre({**{k: v.cpu() for k, v in obs.items()}, "task": TASK_SENTENCE})

    def predict_chunk():
        policy._text_cache.clear()  # count the language tower in every chunk, like the peers do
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


def peer_features(sizes: Sizes):
    from lerobot.configs import FeatureType, PolicyFeature

    camera = PolicyFeature(FeatureType.VISUAL, (3, sizes.static, sizes.static))
    inputs = {STATE: PolicyFeature(FeatureType.STATE, (STATE_DIM,)), STATIC: camera, GRIPPER: camera}
    return inputs, {"action": PolicyFeature(FeatureType.ACTION, (ACTION_DIM,))}


def ten_steps_kwargs(steps: int | None) -> dict:
    """None: the peer's default (100 DDPM steps); an int: that many DDIM steps."""
    return {} if steps is None else {"noise_scheduler_type": "DDIM", "num_inference_steps": steps}


@contextlib.contextmanager
def random_clip_from_pretrained(sizes: Sizes):
    """Make CLIPVisionModel/CLIPTextModel.from_pretrained build randomly initialised models of the
    configured sizes instead of downloading weights (the Hub is not reachable here)."""
    from transformers import (
        CLIPTextConfig,
        CLIPTextModel,
        CLIPVisionConfig,
        CLIPVisionModel,
    )

    originals = CLIPVisionModel.from_pretrained, CLIPTextModel.from_pretrained
    CLIPVisionModel.from_pretrained = classmethod(lambda cls, *a, **k: cls(CLIPVisionConfig(**sizes.clip_vision)))
    CLIPTextModel.from_pretrained = classmethod(lambda cls, *a, **k: cls(CLIPTextConfig(**sizes.clip_text)))
    try:
        yield
    finally:
        CLIPVisionModel.from_pretrained, CLIPTextModel.from_pretrained = originals


def peer_bench(kind: str, steps: int | None, sizes: Sizes, device: torch.device) -> Bench:
    inputs, outputs = peer_features(sizes)
    if kind == "diffusion":
        from lerobot.policies.diffusion.configuration_diffusion import DiffusionConfig
        from lerobot.policies.diffusion.modeling_diffusion import DiffusionPolicy

        config = DiffusionConfig(
            input_features=inputs,
            output_features=outputs,
            device=device.type,
            pretrained_backbone_weights=None,
            **sizes.diffusion_overrides,
            **ten_steps_kwargs(steps),
        )
        policy = DiffusionPolicy(config)
        n_steps = policy.diffusion.num_inference_steps
    else:
        from lerobot.policies.multi_task_dit.configuration_multi_task_dit import (
            MultiTaskDiTConfig,
        )
        from lerobot.policies.multi_task_dit.modeling_multi_task_dit import (
            MultiTaskDiTPolicy,
        )

        config = MultiTaskDiTConfig(
            input_features=inputs,
            output_features=outputs,
            device=device.type,
            **sizes.mtdit_overrides,
            **ten_steps_kwargs(steps),
        )
        with random_clip_from_pretrained(sizes):
            policy = MultiTaskDiTPolicy(config)
        n_steps = policy.objective.num_inference_steps
    policy = policy.to(device).eval()
    frame = peer_frame(observation(sizes, device), sizes)
    if kind == "multi_task_dit":
        tokens, mask = clip_tokens([TASK_SENTENCE], device)
        frame.update({"observation.language.tokens": tokens, "observation.language.attention_mask": mask})
    n_obs = config.n_obs_steps
    horizon = config.horizon

    if kind == "diffusion":
        # Offline mode of predict_action_chunk: the n_obs_steps history given in the batch.
        stacked = {
            k: (v.unsqueeze(1).expand(-1, n_obs, *v.shape[1:]) if k in (STATE, STATIC, GRIPPER) else v)
            for k, v in frame.items()
        }

        def predict_chunk():
            policy.reset()
            return policy.predict_action_chunk(stacked)
    else:
        # multi_task_dit's predict_action_chunk reads its observation queues: fill them once.
        policy.reset()
        prepared = policy._prepare_batch(frame)
        from lerobot.policies.utils import populate_queues

        populate_queues(policy._queues, prepared)

        def predict_chunk():
            return policy.predict_action_chunk(dict(prepared))

    def select_action():
        return policy.select_action(dict(frame))

    def train_batch(bs: int) -> dict:
        f = peer_frame(observation(sizes, device, bs, seed=1), sizes)
        g = torch.Generator().manual_seed(2)
        batch = {k: v.unsqueeze(1).expand(-1, n_obs, *v.shape[1:]).contiguous() for k, v in f.items()}
        batch["action"] = (torch.rand(bs, horizon, ACTION_DIM, generator=g) * 2 - 1).to(device)
        batch["action_is_pad"] = torch.zeros(bs, horizon, dtype=torch.bool, device=device)
        if kind == "multi_task_dit":
            tokens, mask = clip_tokens([TASK_SENTENCE] * bs, device)
            batch.update({"observation.language.tokens": tokens, "observation.language.attention_mask": mask})
        return batch

    def reset():
        policy.reset()
        if kind == "multi_task_dit":
            populate_queues(policy._queues, policy._prepare_batch(frame))

    label = "default" if steps is None else f"ddim{steps}"
    return Bench(
        name=f"{kind}_{label}",
        policy=policy,
        predict_chunk=predict_chunk,
        select_action=select_action,
        reset=reset,
        n_action_steps=config.n_action_steps,
        chunk_size=horizon,
        denoising_steps=n_steps,
        params=parameter_counts(policy),
        train_batch=train_batch,
    )


POLICIES: dict[str, Callable[[Sizes, torch.device], Bench]] = {
    "mdt_paper_d": lambda s, d: mdt_bench("paper_d", s, d),
    "mdt_code_mdt": lambda s, d: mdt_bench("code_mdt", s, d),
    "mdt_cpu": lambda s, d: mdt_bench("cpu", s, d),
    "diffusion_default": lambda s, d: peer_bench("diffusion", None, s, d),
    "diffusion_ddim10": lambda s, d: peer_bench("diffusion", 10, s, d),
    "multi_task_dit_default": lambda s, d: peer_bench("multi_task_dit", None, s, d),
    "multi_task_dit_ddim10": lambda s, d: peer_bench("multi_task_dit", 10, s, d),
}


# ------------------------------------------------------------------------------------------------
# Inference


def measure_inference(bench: Bench, device: torch.device, repeats: int, peak_flops: float) -> dict:
    """ms per chunk (predict_action_chunk) and per executed action (a select_action cycle: one
    replanning, then n_action_steps - 1 calls served from the queue)."""
    with torch.no_grad():
        bench.reset()
        synchronize(device)
        start = time.perf_counter()
        bench.select_action()  # replans: also the warm-up of predict_action_chunk
        synchronize(device)
        first_s = time.perf_counter() - start
        start = time.perf_counter()
        for _ in range(bench.n_action_steps - 1):
            bench.select_action()
        synchronize(device)
        queued_ms = (time.perf_counter() - start) * 1e3
        bench.reset()
        chunk = time_ms(bench.predict_chunk, device, repeats, warmup=0, estimate_s=first_s)
        flops = count_flops(bench.predict_chunk)
    seconds = chunk["median_ms"] / 1e3
    return {
        "chunk_ms": chunk["median_ms"],
        "chunk_samples_ms": chunk["samples_ms"],
        "repeats": chunk["repeats"],
        "action_ms": (chunk["median_ms"] + queued_ms) / bench.n_action_steps,
        "queued_action_ms": queued_ms / max(1, bench.n_action_steps - 1),
        "n_action_steps": bench.n_action_steps,
        "chunk_size": bench.chunk_size,
        "denoising_steps": bench.denoising_steps,
        "params": bench.params,
        "flops_per_chunk": flops,
        "achieved_flops_per_s": flops / seconds,
        "fraction_of_matmul_peak": flops / seconds / peak_flops,
    }


def mdt_chunk_without_reuse(policy, batch: dict) -> Tensor:
    """MDT's predict_action_chunk with nothing reused across denoising steps: the frozen towers,
    the observation and goal tokens (text tower included) and the encoder run at every step."""
    from lerobot_mdt.edm import edm_denoised, get_sampler, get_schedule

    model, config = policy.acting_model(), policy.config

    def denoise(x: Tensor, sigma: Tensor) -> Tensor:
        cameras, states = policy._observation_inputs(batch, augment=False)
        obs_tokens = model.observation_tokens(cameras, states)
        policy._text_cache.clear()
        goal_token = policy._goal_tokens(model, batch)
        context = model.context(goal_token, obs_tokens, sigma if model.sigma_token else None)
        return edm_denoised(x, model.denoiser_output(x, sigma, context), sigma, config.sigma_data)

    device = batch[next(k for k in batch if isinstance(batch[k], Tensor))].device
    sigmas = get_schedule(config.noise_schedule)(
        config.num_inference_steps, config.sigma_min, config.sigma_max, device=device
    )
    x = torch.randn(1, config.chunk_size, config.action_feature.shape[0], device=device) * config.sigma_max
    return get_sampler(config.sampler)(denoise, x, sigmas)


def measure_mdt_reuse(bench: Bench, device: torch.device, repeats: int) -> dict:
    """Chunk with reuse (the policy) vs without; the once-per-chunk work; one denoising step."""
    policy = bench.policy
    batch = bench.batch
    model = policy.acting_model()
    sigma = torch.full((1,), 1.0, device=device)
    x = torch.randn(1, policy.config.chunk_size, ACTION_DIM, device=device)
    state: dict = {}

    def encode():
        """The noise-independent work MDT does once per chunk."""
        policy._text_cache.clear()
        cameras, states = policy._observation_inputs(batch, augment=False)
        obs_tokens = model.observation_tokens(cameras, states)
        goal_token = policy._goal_tokens(model, batch)
        state["obs"], state["goal"] = obs_tokens, goal_token
        state["context"] = None if model.sigma_token else model.context(goal_token, obs_tokens, None)

    def step():
        """One denoising step given the encoded observation (the encoder too for sigma tokens)."""
        context = (
            state["context"] if state["context"] is not None else model.context(state["goal"], state["obs"], sigma)
        )
        return model.denoiser_output(x, sigma, context)

    with torch.no_grad():
        encode_t = time_ms(encode, device, repeats)
        step_t = time_ms(step, device, repeats)
        with_t = time_ms(bench.predict_chunk, device, repeats)
        without_t = time_ms(lambda: mdt_chunk_without_reuse(policy, batch), device, repeats)
        without_flops = count_flops(lambda: mdt_chunk_without_reuse(policy, batch))
    encode_ms, step_ms, chunk_ms = encode_t["median_ms"], step_t["median_ms"], with_t["median_ms"]
    single_forward = encode_ms + step_ms
    n = policy.config.num_inference_steps
    return {
        "denoising_steps": n,
        "encode_once_ms": encode_ms,
        "denoising_step_ms": step_ms,
        "single_forward_ms": single_forward,
        "chunk_with_reuse_ms": chunk_ms,
        "chunk_without_reuse_ms": without_t["median_ms"],
        "flops_without_reuse": without_flops,
        "speedup_from_reuse": without_t["median_ms"] / chunk_ms,
        # Target: chunk <= 2 x (one full forward = once-per-chunk encoding + one denoising step).
        "chunk_over_single_forward": chunk_ms / single_forward,
        # Stricter reading: chunk <= encoding + 2 denoising steps.
        "chunk_over_encode_plus_2_steps": chunk_ms / (encode_ms + 2 * step_ms),
        "chunk_over_one_step": chunk_ms / step_ms,
        "encode_share_of_chunk": encode_ms / chunk_ms,
    }


# ------------------------------------------------------------------------------------------------
# Training and data loading


def measure_training(bench: Bench, device: torch.device, batch_size: int, repeats: int) -> dict:
    policy = bench.policy
    batch = bench.train_batch(batch_size)
    optimizer = torch.optim.AdamW(policy.get_optim_params(), lr=1e-4)
    policy.train()

    def train_step():
        loss, _ = policy.forward(batch)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        bench.after_step()

    try:
        t = time_ms(train_step, device, repeats, warmup=1)
    finally:
        policy.eval()
        optimizer.zero_grad(set_to_none=True)
    return {"batch_size": batch_size, "step_ms": t["median_ms"], "samples_per_s": batch_size / (t["median_ms"] / 1e3)}


def measure_data_loading(sizes: Sizes, batch_size: int, num_workers: int, n_batches: int) -> dict:
    """MDT batches (one frame of both cameras + state, 10-action chunks) from a generated play dataset."""
    from lerobot.datasets import LeRobotDataset

    from gym_calvin.data.dataset import FPS
    from gym_calvin.data.synthetic import write_synthetic_play_dataset

    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "play"
        write_synthetic_play_dataset(
            root, num_episodes=sizes.dataset_episodes, frames_per_episode=sizes.dataset_frames, cameras=True
        )
        dataset = LeRobotDataset(
            "local/synthetic_play", root=root, delta_timestamps={"action": [i / FPS for i in range(10)]}
        )
        loader = torch.utils.data.DataLoader(
            dataset, batch_size=batch_size, shuffle=True, num_workers=num_workers, drop_last=True
        )
        iterator = iter(_cycle(loader))
        next(iterator)  # warm-up: workers start, decoders open
        start = time.perf_counter()
        for _ in range(n_batches):
            batch = next(iterator)
        seconds = time.perf_counter() - start
        shapes = {k: list(v.shape) for k, v in batch.items() if isinstance(v, Tensor)}
    return {
        "batch_size": batch_size,
        "num_workers": num_workers,
        "batches": n_batches,
        "samples_per_s": n_batches * batch_size / seconds,
        "frames_in_dataset": sizes.dataset_episodes * sizes.dataset_frames,
        "shapes": shapes,
    }


def _cycle(loader):
    while True:
        yield from loader


# ------------------------------------------------------------------------------------------------
# Env


ENV_OBS_TYPES = {"both_cameras": "pixels_agent_pos", "static_camera": "pixels_static", "state_only": "state"}


def env_available() -> str | None:
    """None when gym_calvin's env can be imported, else why not."""
    try:
        from gym_calvin.env import CalvinEnv  # noqa: F401
    except Exception as error:  # noqa: BLE001 (report whatever stops the env)
        return f"{type(error).__name__}: {error}"
    return None


def measure_env_steps(obs_type: str, steps: int, resets: int, seed: int = 0) -> dict:
    """Steps/s of one CalvinEnv with random actions (resets on termination are not timed), and reset time."""
    import numpy as np

    from gym_calvin.env import CalvinEnv

    env = CalvinEnv(obs_type=obs_type)
    rng = np.random.default_rng(seed)
    try:
        env.reset(seed=seed)
        reset_ms = []
        for i in range(resets):
            start = time.perf_counter()
            env.reset(seed=seed + 1 + i)
            reset_ms.append((time.perf_counter() - start) * 1e3)
        env.step(env.action_space.sample())  # warm-up
        elapsed = 0.0
        for _ in range(steps):
            action = rng.uniform(-1, 1, size=7).astype(np.float32)
            start = time.perf_counter()
            _, _, terminated, truncated, _ = env.step(action)
            elapsed += time.perf_counter() - start
            if terminated or truncated:
                env.reset()
    finally:
        env.close()
    return {"steps": steps, "steps_per_s": steps / elapsed, "reset_ms": statistics.median(reset_ms)}


def _make_env(obs_type: str):
    def make():
        from gym_calvin.env import CalvinEnv

        return CalvinEnv(obs_type=obs_type)

    return make


def measure_vector_env(n_envs: int, obs_type: str, steps: int) -> dict:
    """Total env steps/s of n_envs CalvinEnvs in gymnasium's AsyncVectorEnv (one process each)."""
    import gymnasium as gym
    import numpy as np

    envs = gym.vector.AsyncVectorEnv([_make_env(obs_type) for _ in range(n_envs)])
    try:
        envs.reset(seed=0)
        rng = np.random.default_rng(0)
        envs.step(rng.uniform(-1, 1, size=(n_envs, 7)).astype(np.float32))  # warm-up
        start = time.perf_counter()
        for _ in range(steps):
            envs.step(rng.uniform(-1, 1, size=(n_envs, 7)).astype(np.float32))
        seconds = time.perf_counter() - start
    finally:
        envs.close()
    return {"n_envs": n_envs, "vector_steps": steps, "env_steps_per_s": n_envs * steps / seconds}


def load_env_benchmark():
    """scripts/benchmark_env.py's `measure_env` (steps/s, reset time, per-part breakdown), if present."""
    import importlib.util

    path = Path(__file__).resolve().parent / "benchmark_env.py"
    if not path.exists():
        return None
    spec = importlib.util.spec_from_file_location("benchmark_env", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.measure_env


def measure_env_section(sizes: Sizes) -> dict:
    reason = env_available()
    if reason is not None:
        return {"skipped": f"gym_calvin env not usable: {reason}"}
    measure_env = load_env_benchmark()
    result = {}
    for name, obs_type in ENV_OBS_TYPES.items():
        steps = sizes.env_state_steps if obs_type == "state" else sizes.env_steps
        if measure_env is not None:
            result[name] = measure_env(obs_type=obs_type, steps=steps)
        else:
            result[name] = measure_env_steps(obs_type, steps, sizes.env_resets)
    result["parallel_both_cameras"] = [
        measure_vector_env(n, "pixels_agent_pos", sizes.env_vector_steps) for n in (1, 2)
    ]
    return result


# ------------------------------------------------------------------------------------------------
# Ratios and report


def ratio(results: dict, a: str, b: str, key: str) -> float | None:
    """results[b][key] / results[a][key]: how many times lower `a` is than `b`."""
    if a in results and b in results and results[a].get(key):
        return results[b][key] / results[a][key]
    return None


def compute_ratios(report: dict) -> dict:
    inference = report["inference"]
    ratios = {}
    for mdt in (k for k in inference if k.startswith("mdt_")):
        for peer in ("multi_task_dit_default", "multi_task_dit_ddim10", "diffusion_default", "diffusion_ddim10"):
            for key, unit in (("chunk_ms", "per_chunk"), ("action_ms", "per_action")):
                value = ratio(inference, mdt, peer, key)
                if value is not None:
                    ratios[f"{peer}/{mdt}_{unit}"] = value
    training = report.get("training", {})
    for mdt in (k for k in training if k.startswith("mdt_")):
        for peer in ("multi_task_dit_default", "diffusion_default"):
            if peer in training and mdt in training:
                ratios[f"{mdt}/{peer}_train_samples_per_s"] = (
                    training[mdt]["samples_per_s"] / training[peer]["samples_per_s"]
                )
    return ratios


def targets(report: dict) -> dict:
    r, env = report["ratios"], report.get("env", {})
    out = {}
    for mdt in ("mdt_paper_d", "mdt_code_mdt", "mdt_cpu"):
        if f"multi_task_dit_default/{mdt}_per_chunk" in r:
            value = r[f"multi_task_dit_default/{mdt}_per_chunk"]
            out[f"{mdt}: >=10x lower chunk latency than multi_task_dit (default)"] = {
                "value": value,
                "reached": value >= 10,
            }
        if f"diffusion_default/{mdt}_per_chunk" in r:
            value = r[f"diffusion_default/{mdt}_per_chunk"]
            out[f"{mdt}: >=3x lower chunk latency than diffusion (default)"] = {"value": value, "reached": value >= 3}
    for mdt, reuse in report.get("reuse", {}).items():
        value = reuse["chunk_over_single_forward"]
        out[f"{mdt}: chunk <= 2x single forward (encoding + 1 step)"] = {"value": value, "reached": value <= 2}
    if "both_cameras" in env:
        value = env["both_cameras"]["steps_per_s"]
        out["gym_calvin >= 60 steps/s, both cameras"] = {"value": value, "reached": value >= 60}
        value = env["state_only"]["steps_per_s"]
        out["gym_calvin >= 400 steps/s, state only"] = {"value": value, "reached": value >= 400}
    return out


def _si(x: float | None, unit: str = "") -> str:
    if x is None:
        return "-"
    for factor, prefix in ((1e12, "T"), (1e9, "G"), (1e6, "M"), (1e3, "k")):
        if abs(x) >= factor:
            return f"{x / factor:.2f} {prefix}{unit}"
    return f"{x:.2f} {unit}".rstrip()


def markdown(report: dict) -> str:
    m = report["machine"]
    lines = [
        (
            f"Machine: {m['cpu']} ({m['cores']} cores visible, torch threads {m['torch_threads']}), "
            f"torch {m['torch']}, device {m['device']}{' (' + m['gpu'] + ')' if m.get('gpu') else ''}; "
            f"load average at start {m['load_average_start']}, at end {m.get('load_average_end')}."
        ),
        f"Command: `{report['command']}`",
        "",
        f"Matmul ({report['matmul']['n']}x{report['matmul']['n']} fp32): "
        f"{_si(report['matmul']['flops_per_s'], 'FLOP/s')}",
        "",
        "### Inference (batch 1)",
        "",
        "| policy | denoising steps | chunk (actions predicted / executed) | ms per chunk | ms per executed action "
        "| params (trainable / frozen) | FLOPs per chunk | achieved FLOP/s | of matmul peak |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for name, r in report["inference"].items():
        p = r["params"]
        lines.append(
            f"| {name} | {r['denoising_steps']} | {r['chunk_size']} / {r['n_action_steps']} | {r['chunk_ms']:.1f} | "
            f"{r['action_ms']:.2f} | {_si(p['trainable'])} / {_si(p['frozen'])} | {_si(r['flops_per_chunk'])} | "
            f"{_si(r['achieved_flops_per_s'])} | {100 * r['fraction_of_matmul_peak']:.0f}% |"
        )
    if report.get("reuse"):
        lines += [
            "",
            "### MDT: reuse of noise-independent work across denoising steps",
            "",
            "| policy | once-per-chunk encoding ms | one denoising step ms | chunk with reuse ms "
            "| chunk without reuse ms | speed-up | chunk / (encoding + 1 step) | chunk / (encoding + 2 steps) "
            "| FLOPs without reuse |",
            "|---|---|---|---|---|---|---|---|---|",
        ]
        for name, r in report["reuse"].items():
            lines.append(
                f"| {name} | {r['encode_once_ms']:.1f} | {r['denoising_step_ms']:.2f} | "
                f"{r['chunk_with_reuse_ms']:.1f} | {r['chunk_without_reuse_ms']:.1f} | "
                f"{r['speedup_from_reuse']:.2f}x | {r['chunk_over_single_forward']:.2f} | "
                f"{r['chunk_over_encode_plus_2_steps']:.2f} | {_si(r['flops_without_reuse'])} |"
            )
    if report.get("training"):
        lines += [
            "",
            "### Training step (forward + backward + optimiser)",
            "",
            "| policy | batch | ms per step | samples/s |",
            "|---|---|---|---|",
        ]
        for name, r in report["training"].items():
            lines.append(f"| {name} | {r['batch_size']} | {r['step_ms']:.0f} | {r['samples_per_s']:.2f} |")
    if report.get("data_loading"):
        lines += [
            "",
            "### Data loading (MDT batches: both cameras, state, 10-action chunks)",
            "",
            "| batch | workers | samples/s |",
            "|---|---|---|",
        ]
        for r in report["data_loading"]:
            lines.append(f"| {r['batch_size']} | {r['num_workers']} | {r['samples_per_s']:.1f} |")
    env = report.get("env")
    if env:
        lines += ["", "### gym_calvin env", ""]
        if "skipped" in env:
            lines.append(env["skipped"])
        else:
            lines += ["| observation | steps/s | reset ms | ms per step by part |", "|---|---|---|---|"]
            for name in ENV_OBS_TYPES:
                parts = ", ".join(f"{k} {v:.2f}" for k, v in env[name].get("ms_per_step", {}).items()) or "-"
                lines.append(f"| {name} | {env[name]['steps_per_s']:.1f} | {env[name]['reset_ms']:.1f} | {parts} |")
            lines += ["", "| AsyncVectorEnv, both cameras | total env steps/s |", "|---|---|"]
            for r in env["parallel_both_cameras"]:
                lines.append(f"| {r['n_envs']} env(s) | {r['env_steps_per_s']:.1f} |")
    if report.get("errors"):
        lines += ["", "### Errors", ""] + [f"- {k}: {v}" for k, v in report["errors"].items()]
    lines += ["", "### Ratios (computed in this run)", "", "| ratio | value |", "|---|---|"]
    lines += [f"| {k} | {v:.2f} |" for k, v in report["ratios"].items()]
    lines += ["", "### Targets", "", "| target | measured | reached |", "|---|---|---|"]
    lines += [f"| {k} | {v['value']:.2f} | {'yes' if v['reached'] else 'no'} |" for k, v in report["targets"].items()]
    return "\n".join(lines) + "\n"


def machine_info(device: torch.device) -> dict:
    cpu = platform.processor() or "unknown"
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    info = {
        "cpu": cpu,
        "cores": os.cpu_count(),
        "torch_threads": torch.get_num_threads(),
        "torch": torch.__version__,
        "python": platform.python_version(),
        "device": device.type,
        "load_average_start": _load(),
    }
    if device.type == "cuda":
        info["gpu"] = torch.cuda.get_device_name(device)
    return info


def _load() -> str | None:
    with contextlib.suppress(OSError):
        return " ".join(f"{x:.2f}" for x in os.getloadavg())
    return None


# ------------------------------------------------------------------------------------------------


def measure_policy(name, sizes, device, args, report, peak, train_repeats, log) -> None:
    bench = POLICIES[name](sizes, device)
    report["inference"][name] = measure_inference(bench, device, args.repeats, peak)
    log(f"{name}: {report['inference'][name]['chunk_ms']:.1f} ms per chunk")
    if name.startswith("mdt_"):
        report["reuse"][name] = measure_mdt_reuse(bench, device, args.repeats)
        log(f"{name}: reuse speed-up {report['reuse'][name]['speedup_from_reuse']:.2f}x")
    # Training does not depend on the number of inference steps: once per network.
    if not args.skip_training and not name.endswith("_ddim10"):
        report["training"][name] = measure_training(bench, device, sizes.train_batch, train_repeats)
        log(f"{name}: {report['training'][name]['samples_per_s']:.2f} training samples/s")


def run(args: argparse.Namespace) -> dict:
    device = torch.device(args.device)
    sizes = QUICK if args.quick else FULL
    torch.manual_seed(0)
    BUDGET_S["value"] = args.budget_s
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    report: dict = {
        "machine": machine_info(device),
        "command": " ".join([Path(sys.executable).name, *sys.argv]) if args.command is None else args.command,
        "quick": args.quick,
        "repeats": args.repeats,
        "budget_s": args.budget_s,
    }
    log = (lambda *a: None) if args.quiet else (lambda *a: print(*a, file=sys.stderr, flush=True))
    report["matmul"] = measure_matmul(device, sizes.matmul_n, args.repeats)
    log(f"matmul: {_si(report['matmul']['flops_per_s'], 'FLOP/s')}")
    peak = report["matmul"]["flops_per_s"]
    names = args.policies or list(POLICIES)
    report["inference"], report["reuse"], report["training"] = {}, {}, {}
    train_repeats = sizes.train_repeats or args.repeats
    report["errors"] = {}
    for name in names:
        try:
            measure_policy(name, sizes, device, args, report, peak, train_repeats, log)
        except Exception as error:  # noqa: BLE001 (one broken policy must not lose the whole run)
            report["errors"][name] = f"{type(error).__name__}: {error}"
            log(f"{name}: FAILED {report['errors'][name]}")
        gc.collect()
        if device.type == "cuda":
            torch.cuda.empty_cache()
    if not args.skip_training:
        try:
            report["data_loading"] = [
                measure_data_loading(sizes, sizes.train_batch, workers, sizes.loader_batches) for workers in (0, 2)
            ]
            log(f"data loading: {[round(r['samples_per_s'], 1) for r in report['data_loading']]} samples/s")
        except Exception as error:  # noqa: BLE001
            report["errors"]["data_loading"] = f"{type(error).__name__}: {error}"
    if not args.skip_env:
        try:
            report["env"] = measure_env_section(sizes)
            log(f"env: {report['env']}")
        except Exception as error:  # noqa: BLE001
            report["errors"]["env"] = f"{type(error).__name__}: {error}"
    report["machine"]["load_average_end"] = _load()
    report["ratios"] = compute_ratios(report)
    report["targets"] = targets(report)
    out = Path(args.output_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / "benchmark.json").write_text(json.dumps(report, indent=2, default=str))
    (out / "benchmark.md").write_text(markdown(report))
    return report


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--device", default="cpu", help="cpu or cuda (default cpu)")
    parser.add_argument("--repeats", type=int, default=5, help="timed repetitions per measurement (median reported)")
    parser.add_argument("--output-dir", default="outputs/benchmark", help="where benchmark.json and benchmark.md go")
    parser.add_argument("--skip-env", action="store_true", help="skip the gym_calvin measurements")
    parser.add_argument("--skip-training", action="store_true", help="skip training steps and data loading")
    parser.add_argument("--quick", action="store_true", help="tiny sizes everywhere (tests, smoke runs)")
    parser.add_argument("--policies", nargs="*", choices=list(POLICIES), help="a subset of the policies (default all)")
    parser.add_argument("--threads", type=int, default=None, help="torch.set_num_threads (default: torch's choice)")
    parser.add_argument(
        "--budget-s",
        type=float,
        default=60.0,
        help="wall-clock budget per measurement: fewer repeats for slow ones (min 1)",
    )
    parser.add_argument("--quiet", action="store_true", help="no progress on stderr")
    parser.add_argument("--command", default=None, help=argparse.SUPPRESS)
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> None:
    report = run(parse_args(argv))
    print(markdown(report))


if __name__ == "__main__":
    main()
