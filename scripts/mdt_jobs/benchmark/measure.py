"""Measurements of one `Bench`: inference (chunk and executed action), MDT's reuse of
noise-independent work across denoising steps, and training steps."""

from __future__ import annotations

import contextlib
import time
from functools import partial

import torch
from torch import Tensor

from mdt_jobs.benchmark.policies import ACTION_DIM, Bench
from mdt_jobs.benchmark.timing import Timer, count_flops


def measure_inference(bench: Bench, timer: Timer, repeats: int, peak_flops: float) -> dict:
    """ms per chunk (predict_action_chunk) and per executed action (a select_action cycle: one
    replanning, then n_action_steps - 1 calls served from the queue)."""
    with torch.no_grad():
        bench.reset()
        first_s = timer.seconds(bench.select_action)  # replans: also the warm-up of the chunk
        start = time.perf_counter()
        for _ in range(bench.n_action_steps - 1):
            bench.select_action()
        timer.synchronize()
        queued_ms = (time.perf_counter() - start) * 1e3
        chunk = timer.time_ms(bench.predict_chunk, repeats, warmup=0, estimate_s=first_s)
        flops = count_flops(bench.predict_chunk)
    seconds = chunk["median_ms"] / 1e3
    return {
        "family": bench.family,
        "variant": bench.variant,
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
    model = policy.acting_model()

    def network(x_in: Tensor, c_noise: Tensor, sigma: Tensor) -> Tensor:
        obs_tokens = model.observation_tokens(*policy.observations(batch, augment=False))
        policy.goals.clear_text_cache()
        goal_token = policy.goals.goal_tokens(model, batch, obs_tokens.shape[0])
        context = model.context(goal_token, obs_tokens, c_noise if model.sigma_token else None)
        return model.denoiser_output(x_in, c_noise, sigma, context)

    device = next(v for v in batch.values() if isinstance(v, Tensor)).device
    return policy.denoiser.sample(network, chunk_shape(policy), policy.denoiser.sampling_sigmas(device))


def mdt_chunk_without_decoder_cache(policy, batch: dict) -> Tensor:
    """MDT's predict_action_chunk with AdaLN, the encoder run once but without the decoder's cache:
    the cross-attention keys/values and the AdaLN modulations recomputed at every step."""
    model = policy.acting_model()
    policy.goals.clear_text_cache()
    obs_tokens = model.observation_tokens(*policy.observations(batch, augment=False))
    context = model.context(policy.goals.goal_tokens(model, batch, obs_tokens.shape[0]), obs_tokens, None)

    def network(x_in: Tensor, c_noise: Tensor, sigma: Tensor) -> Tensor:
        return model.denoiser_output(x_in, c_noise, sigma, context)

    return policy.denoiser.sample(network, chunk_shape(policy), policy.denoiser.sampling_sigmas(context.device))


def chunk_shape(policy, batch_size: int = 1) -> tuple[int, int, int]:
    return (batch_size, policy.config.chunk_size, ACTION_DIM)


def measure_mdt_reuse(bench: Bench, timer: Timer, repeats: int) -> dict:
    """Chunk with reuse (the policy) vs without; the once-per-chunk work; one denoising step."""
    policy, batch = bench.policy, bench.batch
    model = policy.acting_model()
    sigma = torch.full((1,), 1.0, device=timer.device)
    x = torch.randn(1, policy.config.chunk_size, ACTION_DIM, device=timer.device)
    state: dict = {}

    def encode():
        """The noise-independent work MDT does once per chunk."""
        policy.goals.clear_text_cache()
        obs_tokens = model.observation_tokens(*policy.observations(batch, augment=False))
        goal_token = policy.goals.goal_tokens(model, batch, obs_tokens.shape[0])
        state["obs"], state["goal"] = obs_tokens, goal_token
        state["context"] = None if model.sigma_token else model.context(goal_token, obs_tokens, None)

    def step():
        """One denoising step given the encoded observation (the encoder too for sigma tokens)."""
        context = state["context"]
        c_noise = policy.denoiser.c_noise(sigma)
        if context is None:
            context = model.context(state["goal"], state["obs"], c_noise)
        return model.denoiser_output(x, c_noise, sigma, context)

    with torch.no_grad():
        encode_t = timer.time_ms(encode, repeats)
        step_t = timer.time_ms(step, repeats)
        with_t = timer.time_ms(bench.predict_chunk, repeats)
        without_t = timer.time_ms(lambda: mdt_chunk_without_reuse(policy, batch), repeats)
        without_flops = count_flops(lambda: mdt_chunk_without_reuse(policy, batch))
        uncached = (
            None
            if model.sigma_token
            else timer.time_ms(lambda: mdt_chunk_without_decoder_cache(policy, batch), repeats)
        )
    encode_ms, step_ms, chunk_ms = encode_t["median_ms"], step_t["median_ms"], with_t["median_ms"]
    single_forward = encode_ms + step_ms
    return {
        "denoising_steps": policy.config.num_inference_steps,
        "encode_once_ms": encode_ms,
        "denoising_step_ms": step_ms,
        "single_forward_ms": single_forward,
        "chunk_with_reuse_ms": chunk_ms,
        "chunk_without_reuse_ms": without_t["median_ms"],
        "flops_without_reuse": without_flops,
        "speedup_from_reuse": without_t["median_ms"] / chunk_ms,
        # The decoder's cache alone (AdaLN only: with a sigma token nothing is cached).
        "chunk_without_decoder_cache_ms": None if uncached is None else uncached["median_ms"],
        "speedup_from_decoder_cache": None if uncached is None else uncached["median_ms"] / chunk_ms,
        # Target: chunk <= 2 x (one full forward = once-per-chunk encoding + one denoising step).
        "chunk_over_single_forward": chunk_ms / single_forward,
        # Stricter reading: chunk <= encoding + 2 denoising steps.
        "chunk_over_encode_plus_2_steps": chunk_ms / (encode_ms + 2 * step_ms),
        "chunk_over_one_step": chunk_ms / step_ms,
        "encode_share_of_chunk": encode_ms / chunk_ms,
    }


def measure_training(
    bench: Bench, timer: Timer, batch_size: int, repeats: int, autocast_dtype: torch.dtype | None = None
) -> dict:
    """ms and samples/s of forward + backward + AdamW step at `batch_size`, the forward under
    autocast to `autocast_dtype` if given."""
    policy = bench.policy
    batch = bench.train_batch(batch_size)
    optimizer = torch.optim.AdamW(policy.get_optim_params(), lr=1e-4)
    policy.train()
    autocast = (
        partial(torch.autocast, timer.device.type, dtype=autocast_dtype) if autocast_dtype else contextlib.nullcontext
    )

    def train_step():
        with autocast():
            loss, _ = policy.forward(batch)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        bench.after_step()

    try:
        t = timer.time_ms(train_step, repeats, warmup=1)
    finally:
        policy.eval()
        optimizer.zero_grad(set_to_none=True)
    return {"batch_size": batch_size, "step_ms": t["median_ms"], "samples_per_s": batch_size / (t["median_ms"] / 1e3)}
