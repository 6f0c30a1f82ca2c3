"""LeRobot's peers under test, built without the Hugging Face Hub: `diffusion` with
`pretrained_backbone_weights=None`, and `multi_task_dit`, whose CLIP towers
(`CLIPVisionModel/CLIPTextModel.from_pretrained`) `random_clip_from_pretrained()` replaces, while the
peer is built, by construction from a `CLIPVisionConfig`/`CLIPTextConfig` of
openai/clip-vit-base-patch16's sizes (random weights). Its text tokens come from open_clip's bundled
copy of the same CLIP BPE vocabulary. Both peers require all cameras to have one shape, so they get
the 84x84 gripper image upsampled to 200x200 (outside the timed region); multi_task_dit also gets
`image_resize_shape=(224, 224)` (its default 224 crop does not fit a 200x200 image, and HF CLIP only
takes its native 224 input).
"""

from __future__ import annotations

import contextlib

import torch
from lerobot.configs import FeatureType, PolicyFeature
from lerobot.utils.constants import OBS_IMAGES

from mdt_jobs.benchmark.policies import (
    ACTION_DIM,
    GRIPPER,
    STATE,
    STATE_DIM,
    STATIC,
    TASK_SENTENCE,
    Bench,
    Sizes,
    clip_tokens,
    observation,
    parameter_counts,
    peer_frame,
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
