"""EDM diffusion (Karras et al. 2022) as MDT uses it: preconditioning, training noise, schedules, samplers.

Everything here is a pure function of tensors; results live on the caller's device and dtype.
A denoiser is any callable ``denoise(x, sigma) -> x0_hat`` with ``sigma`` of shape (B,).
"""

import itertools
import math
from collections.abc import Callable

import torch
from torch import Tensor

Denoiser = Callable[[Tensor, Tensor], Tensor]
NoiseSampler = Callable[[Tensor], Tensor]  # x -> standard normal noise shaped like x

SIGMA_DATA = 0.5  # MDT paper and code: sigma_data = 0.5 (docs/mdt.md, Diffusion)
TRAIN_NOISE_LOC = math.log(0.5)  # MDT code: log-logistic training noise, loc = ln 0.5
TRAIN_NOISE_SCALE = 0.5  # MDT code: log-logistic scale 0.5
TRAIN_SIGMA_MIN = 1e-3  # MDT code: training noise truncated to [0.001, 80]
TRAIN_SIGMA_MAX = 80.0
KARRAS_RHO = 7.0  # Karras et al. 2022, eq. 5: rho = 7
SAMPLING_SIGMA_MAX = 80.0  # MDT code: sampling starts from N(0, 80^2 I)
SAMPLING_SIGMA_MIN = 1e-3  # ours: the training noise's lower bound (the code evaluates ABCD with 1.0)


def _expand_like(sigma: Tensor, x: Tensor) -> Tensor:
    """Reshape a per-sample sigma (B,) (or a scalar) so that it broadcasts against x (B, ...)."""
    sigma = torch.as_tensor(sigma, device=x.device)
    if sigma.ndim == 0:
        return sigma
    if sigma.ndim != 1 or sigma.shape[0] != x.shape[0]:
        raise ValueError(
            f"sigma must be a scalar or have shape (B,) with B = x.shape[0] = {x.shape[0]}, "
            f"got shape {tuple(sigma.shape)}"
        )
    return sigma.reshape(-1, *([1] * (x.ndim - 1)))


# ----------------------------------------------------------------------------------------------------
# Preconditioning (Karras et al. 2022, Table 1)


def edm_scalings(sigma: Tensor, sigma_data: float = SIGMA_DATA) -> tuple[Tensor, Tensor, Tensor]:
    """c_skip, c_out, c_in for noise level sigma; D(x) = c_skip x + c_out F(c_in x)."""
    sigma = torch.as_tensor(sigma)
    total_var = sigma**2 + sigma_data**2
    c_skip = sigma_data**2 / total_var
    c_out = sigma * sigma_data / total_var.sqrt()
    c_in = total_var.rsqrt()
    return c_skip, c_out, c_in


def noise_conditioning(sigma: Tensor) -> Tensor:
    """c_noise = ln(sigma) / 4, the noise level the network is conditioned on."""
    return torch.as_tensor(sigma).log() / 4


def edm_training_target(x0: Tensor, x_noisy: Tensor, sigma: Tensor, sigma_data: float = SIGMA_DATA) -> Tensor:
    """Regression target for the raw network output F: (x0 - c_skip x_noisy) / c_out.

    A plain MSE between F and this target equals EDM's lambda(sigma)-weighted denoising loss,
    so no further loss weighting is needed. sigma must be positive (c_out vanishes at 0).
    """
    c_skip, c_out, _ = edm_scalings(_expand_like(sigma, x0), sigma_data)
    return (x0 - c_skip * x_noisy) / c_out


def edm_denoised(x_noisy: Tensor, F_out: Tensor, sigma: Tensor, sigma_data: float = SIGMA_DATA) -> Tensor:
    """Denoised estimate D = c_skip x_noisy + c_out F_out from the raw network output."""
    c_skip, c_out, _ = edm_scalings(_expand_like(sigma, x_noisy), sigma_data)
    return c_skip * x_noisy + c_out * F_out


# ----------------------------------------------------------------------------------------------------
# Training noise


def log_logistic_cdf(x: Tensor, loc: float = TRAIN_NOISE_LOC, scale: float = TRAIN_NOISE_SCALE) -> Tensor:
    """CDF of the log-logistic distribution: ln X is logistic(loc, scale)."""
    return torch.sigmoid((torch.as_tensor(x).log() - loc) / scale)


def sample_truncated_log_logistic(
    shape: tuple[int, ...] | torch.Size,
    loc: float = TRAIN_NOISE_LOC,
    scale: float = TRAIN_NOISE_SCALE,
    min_value: float = TRAIN_SIGMA_MIN,
    max_value: float = TRAIN_SIGMA_MAX,
    generator: torch.Generator | None = None,
    device: torch.device | str | None = None,
    dtype: torch.dtype = torch.float32,
) -> Tensor:
    """Training noise levels from a log-logistic distribution truncated to [min_value, max_value].

    Inverse-CDF sampling with the uniform restricted to [F(min), F(max)], so the truncation is exact
    (no mass piles up at the bounds as with clamping). u and 1 - u are formed separately, which
    keeps the logit accurate in both tails.
    """
    if not 0 < min_value < max_value:
        raise ValueError(f"need 0 < min_value < max_value, got min_value={min_value}, max_value={max_value}")
    if scale <= 0:
        raise ValueError(f"scale must be positive, got {scale}")
    z_min = (math.log(min_value) - loc) / scale
    z_max = (math.log(max_value) - loc) / scale
    cdf_min, cdf_max = _sigmoid(z_min), _sigmoid(z_max)
    survival_max = _sigmoid(-z_max)  # 1 - F(max), without cancellation
    r = torch.rand(shape, generator=generator, device=device, dtype=torch.promote_types(dtype, torch.float32))
    u = cdf_min + (cdf_max - cdf_min) * r
    one_minus_u = survival_max + (cdf_max - cdf_min) * (1 - r)
    return torch.exp(loc + scale * (u.log() - one_minus_u.log())).to(dtype)


def _sigmoid(z: float) -> float:
    """Logistic function, accurate in both tails."""
    if z >= 0:
        return 1 / (1 + math.exp(-z))
    return math.exp(z) / (1 + math.exp(z))


# ----------------------------------------------------------------------------------------------------
# Noise schedules: n sigmas from sigma_max down to sigma_min, then a final 0 (length n + 1)


def _check_schedule(n: int, sigma_min: float, sigma_max: float) -> None:
    if n < 1:
        raise ValueError(f"a schedule needs n >= 1 steps, got {n}")
    if not 0 < sigma_min <= sigma_max:
        raise ValueError(f"need 0 < sigma_min <= sigma_max, got sigma_min={sigma_min}, sigma_max={sigma_max}")


def _append_zero(sigmas: Tensor) -> Tensor:
    return torch.cat([sigmas, sigmas.new_zeros(1)])


def exponential_schedule(n: int, sigma_min: float, sigma_max: float, device=None, dtype=torch.float32) -> Tensor:
    """Log-uniform spacing, exp(linspace(ln sigma_max, ln sigma_min, n)), then 0 (MDT code's default)."""
    _check_schedule(n, sigma_min, sigma_max)
    log_sigmas = torch.linspace(math.log(sigma_max), math.log(sigma_min), n, device=device, dtype=dtype)
    return _append_zero(log_sigmas.exp())


def karras_schedule(
    n: int, sigma_min: float, sigma_max: float, rho: float = KARRAS_RHO, device=None, dtype=torch.float32
) -> Tensor:
    """Karras et al. 2022, eq. 5: uniform spacing in sigma^(1/rho), then 0."""
    _check_schedule(n, sigma_min, sigma_max)
    ramp = torch.linspace(0, 1, n, device=device, dtype=dtype)
    inv_max, inv_min = sigma_max ** (1 / rho), sigma_min ** (1 / rho)
    return _append_zero((inv_max + ramp * (inv_min - inv_max)) ** rho)


def linear_schedule(n: int, sigma_min: float, sigma_max: float, device=None, dtype=torch.float32) -> Tensor:
    """Uniform spacing in sigma, then 0."""
    _check_schedule(n, sigma_min, sigma_max)
    return _append_zero(torch.linspace(sigma_max, sigma_min, n, device=device, dtype=dtype))


SCHEDULES: dict[str, Callable[..., Tensor]] = {
    "exponential": exponential_schedule,
    "karras": karras_schedule,
    "linear": linear_schedule,
}


# ----------------------------------------------------------------------------------------------------
# Samplers: integrate from sigmas[0] to sigmas[-1] = 0; the initial noise x is the caller's


def _steps(sigmas: Tensor) -> list[tuple[float, float]]:
    if sigmas.ndim != 1 or sigmas.shape[0] < 2:
        raise ValueError(f"sigmas must be a 1-d schedule of length >= 2, got shape {tuple(sigmas.shape)}")
    values = sigmas.tolist()
    return list(itertools.pairwise(values))


def _denoise_at(denoise: Denoiser, x: Tensor, sigma: float) -> Tensor:
    return denoise(x, x.new_full((x.shape[0],), sigma))


def _euler_step(x: Tensor, denoised: Tensor, sigma: float, sigma_to: float) -> Tensor:
    """One Euler step of the probability-flow ODE dx/dsigma = (x - D) / sigma."""
    return x + (x - denoised) / sigma * (sigma_to - sigma)


def ancestral_step(sigma_from: float, sigma_to: float, eta: float = 1.0) -> tuple[float, float]:
    """(sigma_down, sigma_up): go deterministically down to sigma_down, then add noise of std sigma_up.

    sigma_down^2 + sigma_up^2 = sigma_to^2; eta = 0 gives sigma_up = 0 (the deterministic ODE step),
    eta = 1 the DDPM-like ancestral step (k-diffusion's rule).
    """
    if sigma_to == 0:
        return 0.0, 0.0
    sigma_up = min(sigma_to, eta * math.sqrt(sigma_to**2 * (sigma_from**2 - sigma_to**2) / sigma_from**2))
    return math.sqrt(sigma_to**2 - sigma_up**2), sigma_up


def sample_ddim(denoise: Denoiser, x: Tensor, sigmas: Tensor) -> Tensor:
    """First-order DPM-Solver in sigma (the MDT code's "ddim"): x' = (s'/s) x + (1 - s'/s) D(x, s).

    Algebraically the Euler step of the probability-flow ODE; with s' = 0 it returns D.
    """
    for sigma, sigma_next in _steps(sigmas):
        ratio = sigma_next / sigma
        x = ratio * x + (1 - ratio) * _denoise_at(denoise, x, sigma)
    return x


def sample_euler(denoise: Denoiser, x: Tensor, sigmas: Tensor) -> Tensor:
    """Euler integration of the probability-flow ODE (Karras et al. 2022, Alg. 1 without correction)."""
    for sigma, sigma_next in _steps(sigmas):
        x = _euler_step(x, _denoise_at(denoise, x, sigma), sigma, sigma_next)
    return x


def sample_euler_ancestral(
    denoise: Denoiser, x: Tensor, sigmas: Tensor, eta: float = 1.0, noise_sampler: NoiseSampler | None = None
) -> Tensor:
    """Euler step down to sigma_down, then fresh noise of std sigma_up (none on the final step to 0).

    noise_sampler(x) draws standard normal noise shaped like x (k-diffusion's argument); default torch.randn_like."""
    noise_sampler = noise_sampler or torch.randn_like
    for sigma, sigma_next in _steps(sigmas):
        sigma_down, sigma_up = ancestral_step(sigma, sigma_next, eta)
        x = _euler_step(x, _denoise_at(denoise, x, sigma), sigma, sigma_down)
        if sigma_up > 0:
            x = x + sigma_up * noise_sampler(x)
    return x


def sample_heun(denoise: Denoiser, x: Tensor, sigmas: Tensor) -> Tensor:
    """Heun's second-order method (Karras et al. 2022, Alg. 1); plain Euler on the final step to 0."""
    for sigma, sigma_next in _steps(sigmas):
        slope = (x - _denoise_at(denoise, x, sigma)) / sigma
        x_euler = x + slope * (sigma_next - sigma)
        if sigma_next == 0:
            x = x_euler
        else:
            slope_next = (x_euler - _denoise_at(denoise, x_euler, sigma_next)) / sigma_next
            x = x + (slope + slope_next) / 2 * (sigma_next - sigma)
    return x


SAMPLERS: dict[str, Callable[..., Tensor]] = {
    "ddim": sample_ddim,
    "euler": sample_euler,
    "euler_ancestral": sample_euler_ancestral,
    "heun": sample_heun,
}


def _lookup(table: dict[str, Callable[..., Tensor]], name: str, kind: str) -> Callable[..., Tensor]:
    if name not in table:
        raise ValueError(f"unknown {kind} {name!r}; valid: {', '.join(sorted(table))}")
    return table[name]


def get_schedule(name: str) -> Callable[..., Tensor]:
    """The schedule function registered under name in SCHEDULES."""
    return _lookup(SCHEDULES, name, "noise schedule")


def get_sampler(name: str) -> Callable[..., Tensor]:
    """The sampler function registered under name in SAMPLERS."""
    return _lookup(SAMPLERS, name, "sampler")
