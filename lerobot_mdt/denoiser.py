"""`EDMDenoiser`: EDM's preconditioning, loss and sampling around MDT's network, in k-diffusion's shape.

k-diffusion's `Denoiser` wraps a raw network F with the four scalings of Karras et al. 2022 (Table 1):
D(x, sigma) = c_skip x + c_out F(c_in x, c_noise). This one does the same for MDT and owns the rest of
EDM that MDT configures: the training noise levels, the loss, the sampling schedule and the sampler.
The network is a callable `network(x_in, c_noise, sigma)` that returns F: `x_in` is the scaled noisy
chunk c_in x, `c_noise` what the network is conditioned on, and `sigma` the raw level, which only a
cache keyed by the sampling schedule's levels reads (`MDTModel.denoising_cache`).
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import Tensor

from .configuration_mdt import MDTConfig
from .edm import (
    NoiseSampler,
    edm_scalings,
    edm_training_target,
    get_sampler,
    get_schedule,
    noise_conditioning,
    sample_truncated_log_logistic,
)

Network = Callable[[Tensor, Tensor, Tensor], Tensor]


class EDMDenoiser:
    """EDM for one MDT config: `scalings`, `loss` (training), `denoise` and `sample` (acting)."""

    def __init__(self, config: MDTConfig):
        self.config = config

    def scalings(self, sigma: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """c_skip, c_out, c_in and c_noise for noise levels sigma (B,)."""
        c_skip, c_out, c_in = edm_scalings(sigma, self.config.sigma_data)
        return c_skip, c_out, c_in, noise_conditioning(sigma)

    def c_noise(self, sigma: Tensor) -> Tensor:
        """The noise conditioning of levels sigma (B,), for a network that also conditions its encoder on it."""
        return noise_conditioning(sigma)

    def training_sigmas(self, batch_size: int, device: torch.device, dtype: torch.dtype) -> Tensor:
        """One noise level per sample from the truncated log-logistic training distribution."""
        c = self.config
        return sample_truncated_log_logistic(
            (batch_size,),
            c.train_noise_loc,
            c.train_noise_scale,
            c.train_sigma_min,
            c.train_sigma_max,
            device=device,
            dtype=dtype,
        )

    def loss(self, network: Network, x0: Tensor, noise: Tensor, sigma: Tensor, valid: Tensor) -> Tensor:
        """Per-sample EDM loss (B,) of clean chunks x0 (B, T, A) noised by `noise` x sigma: the mean
        squared error of F against `edm_training_target` over the valid (unpadded) steps, which is
        EDM's lambda(sigma)-weighted denoising loss."""
        x_noisy = x0 + noise * sigma.view(-1, 1, 1)
        _, _, c_in, c_noise = self.scalings(sigma)
        target = edm_training_target(x0, x_noisy, sigma, self.config.sigma_data)
        error = (network(x_noisy * c_in.view(-1, 1, 1), c_noise, sigma) - target) ** 2
        mask = valid.unsqueeze(-1).to(error.dtype)
        return (error * mask).sum((1, 2)) / (mask.sum((1, 2)) * error.shape[-1]).clamp_min(1.0)

    def denoise(self, network: Network, x: Tensor, sigma: Tensor) -> Tensor:
        """D(x, sigma) = c_skip x + c_out F(c_in x, c_noise)."""
        c_skip, c_out, c_in, c_noise = self.scalings(sigma)
        f = network(x * c_in.view(-1, 1, 1), c_noise, sigma)
        return c_skip.view(-1, 1, 1) * x + c_out.view(-1, 1, 1) * f

    def sampling_sigmas(self, device: torch.device | None = None) -> Tensor:
        """The sampling schedule: num_inference_steps noise levels from sigma_max down, then 0."""
        c = self.config
        options = {"rho": c.karras_rho} if c.noise_schedule == "karras" else {}
        return get_schedule(c.noise_schedule)(c.num_inference_steps, c.sigma_min, c.sigma_max, device=device, **options)

    def sample(
        self, network: Network, shape: tuple[int, ...], sigmas: Tensor, noise_sampler: NoiseSampler | None = None
    ) -> Tensor:
        """Chunks of `shape` drawn from noise at sigma_max by the configured sampler over `sigmas`; every
        noise draw comes from noise_sampler(x) when given (one generator per env when acting), else torch's."""
        c = self.config
        x = torch.empty(*shape, device=sigmas.device)
        x = (noise_sampler(x) if noise_sampler is not None else torch.randn_like(x)) * c.sigma_max
        options = {"eta": c.ancestral_eta, "noise_sampler": noise_sampler} if c.sampler == "euler_ancestral" else {}
        return get_sampler(c.sampler)(lambda x, sigma: self.denoise(network, x, sigma), x, sigmas, **options)
