"""EDM preconditioning, training noise, schedules and samplers against their closed forms."""

import math

import pytest
import torch

from lerobot_mdt import edm

SIGMA_DATA = 0.5


# ----------------------------------------------------------------------------------------------------
# Schedules


def test_exponential_schedule_is_geometric_then_zero():
    n, sigma_min, sigma_max = 10, 1e-3, 80.0
    sigmas = edm.exponential_schedule(n, sigma_min, sigma_max, dtype=torch.float64)
    expected = [sigma_max * (sigma_min / sigma_max) ** (i / (n - 1)) for i in range(n)] + [0.0]
    torch.testing.assert_close(sigmas, torch.tensor(expected, dtype=torch.float64))


@pytest.mark.parametrize("name", sorted(edm.SCHEDULES))
@pytest.mark.parametrize("n", [1, 2, 10])
def test_schedules_run_from_sigma_max_down_to_sigma_min_then_zero(name, n):
    sigmas = edm.get_schedule(name)(n, 0.002, 80.0, dtype=torch.float64)
    assert sigmas.shape == (n + 1,) and sigmas.dtype == torch.float64
    assert sigmas[0].item() == pytest.approx(80.0)
    if n > 1:
        assert sigmas[n - 1].item() == pytest.approx(0.002)
    assert sigmas[-1].item() == 0.0
    assert (sigmas[1:] < sigmas[:-1]).all()


def test_linear_schedule_is_evenly_spaced():
    steps = edm.linear_schedule(5, 1.0, 9.0, dtype=torch.float64)[:-1].diff()
    torch.testing.assert_close(steps, torch.full((4,), -2.0, dtype=torch.float64))


def test_karras_schedule_is_evenly_spaced_in_sigma_to_the_one_over_rho():
    rho = 7.0
    sigmas = edm.karras_schedule(8, 0.002, 80.0, rho=rho, dtype=torch.float64)[:-1]
    steps = (sigmas ** (1 / rho)).diff()
    torch.testing.assert_close(steps, steps[:1].expand_as(steps))


@pytest.mark.parametrize("args", [(0, 0.1, 1.0), (5, 0.0, 1.0), (5, 2.0, 1.0)])
def test_schedule_rejects_bad_arguments(args):
    with pytest.raises(ValueError):
        edm.exponential_schedule(*args)


def test_lookups_list_valid_names():
    with pytest.raises(ValueError, match="exponential, karras, linear"):
        edm.get_schedule("cosine")
    with pytest.raises(ValueError, match="ddim, euler, euler_ancestral, heun"):
        edm.get_sampler("dpm++")
    assert edm.get_sampler("ddim") is edm.sample_ddim


# ----------------------------------------------------------------------------------------------------
# Preconditioning


def test_scalings_identities():
    sigma = torch.logspace(-3, math.log10(80.0), 50, dtype=torch.float64)
    c_skip, c_out, c_in = edm.edm_scalings(sigma, SIGMA_DATA)
    one = torch.ones_like(sigma)
    torch.testing.assert_close(c_skip + c_out**2 / SIGMA_DATA**2, one)
    torch.testing.assert_close(c_in**2 * (sigma**2 + SIGMA_DATA**2), one)
    torch.testing.assert_close(c_skip * (sigma**2 + SIGMA_DATA**2), one * SIGMA_DATA**2)
    torch.testing.assert_close(c_out / c_in, sigma * SIGMA_DATA)


def test_noise_conditioning_is_quarter_log_sigma():
    sigma = torch.tensor([1e-3, 0.5, 1.0, 80.0], dtype=torch.float64)
    expected = torch.tensor([math.log(s) / 4 for s in sigma.tolist()], dtype=torch.float64)
    torch.testing.assert_close(edm.noise_conditioning(sigma), expected)


def test_denoised_inverts_training_target_and_mse_is_edm_weighted():
    g = torch.Generator().manual_seed(0)
    x0 = torch.randn(6, 10, 7, generator=g, dtype=torch.float64)
    sigma = torch.tensor([1e-3, 0.05, 0.5, 1.0, 10.0, 80.0], dtype=torch.float64)
    x_noisy = x0 + sigma[:, None, None] * torch.randn(x0.shape, generator=g, dtype=torch.float64)
    target = edm.edm_training_target(x0, x_noisy, sigma, SIGMA_DATA)
    torch.testing.assert_close(edm.edm_denoised(x_noisy, target, sigma, SIGMA_DATA), x0)

    # (F - target)^2 = lambda(sigma) (D(F) - x0)^2 with EDM's lambda = (s^2 + sd^2) / (s sd)^2
    network_output = torch.randn(x0.shape, generator=g, dtype=torch.float64)
    denoised = edm.edm_denoised(x_noisy, network_output, sigma, SIGMA_DATA)
    weight = ((sigma**2 + SIGMA_DATA**2) / (sigma * SIGMA_DATA) ** 2)[:, None, None]
    torch.testing.assert_close((network_output - target) ** 2, weight * (denoised - x0) ** 2)


def test_sigma_must_match_the_batch():
    x = torch.zeros(4, 10, 7)
    with pytest.raises(ValueError, match="shape"):
        edm.edm_denoised(x, x, torch.ones(3))


# ----------------------------------------------------------------------------------------------------
# Truncated log-logistic training noise


def _truncated_cdf(x, min_value, max_value):
    lo, hi = edm.log_logistic_cdf(torch.tensor(min_value)), edm.log_logistic_cdf(torch.tensor(max_value))
    return (edm.log_logistic_cdf(x) - lo) / (hi - lo)


def _ks_statistic(samples, cdf):
    n = samples.numel()
    sorted_samples = samples.double().sort().values
    cdf_values = cdf(sorted_samples)
    ranks = torch.arange(1, n + 1, dtype=torch.float64)
    return torch.maximum(ranks / n - cdf_values, cdf_values - (ranks - 1) / n).max().item()


@pytest.mark.parametrize("bounds", [(1e-3, 80.0), (0.4, 0.6), (5.0, 80.0)])
def test_truncated_log_logistic_matches_analytic_cdf(bounds):
    min_value, max_value = bounds
    n = 20_000
    samples = edm.sample_truncated_log_logistic(
        (n,), min_value=min_value, max_value=max_value, generator=torch.Generator().manual_seed(0)
    )
    assert samples.shape == (n,) and samples.dtype == torch.float32
    assert samples.min() >= min_value and samples.max() <= max_value
    statistic = _ks_statistic(samples, lambda x: _truncated_cdf(x, min_value, max_value))
    assert statistic < 1.95 / math.sqrt(n)  # Kolmogorov critical value at alpha = 0.001


def test_truncated_log_logistic_quantiles_match_mdt():
    samples = edm.sample_truncated_log_logistic((100_000,), generator=torch.Generator().manual_seed(1))
    q05, q95 = torch.quantile(samples, torch.tensor([0.05, 0.95])).tolist()
    # analytic quantiles exp(loc + scale logit(q)); docs/mdt.md quotes about 0.11 and 2.18
    assert q05 == pytest.approx(0.5 * math.exp(0.5 * math.log(0.05 / 0.95)), rel=0.02)
    assert q95 == pytest.approx(0.5 * math.exp(0.5 * math.log(0.95 / 0.05)), rel=0.02)
    assert q05 == pytest.approx(0.11, abs=0.01) and q95 == pytest.approx(2.18, abs=0.03)


def test_truncated_log_logistic_is_reproducible_and_checks_arguments():
    def draw():
        return edm.sample_truncated_log_logistic((3, 4), generator=torch.Generator().manual_seed(7))

    assert torch.equal(draw(), draw())
    assert edm.sample_truncated_log_logistic((2,), dtype=torch.float64).dtype == torch.float64
    with pytest.raises(ValueError):
        edm.sample_truncated_log_logistic((2,), min_value=1.0, max_value=1.0)
    with pytest.raises(ValueError):
        edm.sample_truncated_log_logistic((2,), scale=0.0)


# ----------------------------------------------------------------------------------------------------
# Samplers on a Gaussian target whose exact denoiser is known

MU = torch.tensor([1.0, -0.5, 0.2], dtype=torch.float64)
STD = torch.tensor([0.5, 1.0, 0.25], dtype=torch.float64)
SIGMA_MAX = 80.0


def gaussian_denoiser(x, sigma):
    """E[x0 | x] for x0 ~ N(MU, STD^2), x = x0 + sigma n: (s^2 x + sigma^2 mu) / (s^2 + sigma^2)."""
    assert sigma.shape == (x.shape[0],) and sigma.dtype == x.dtype
    sigma = sigma[:, None]
    return (STD**2 * x + sigma**2 * MU) / (STD**2 + sigma**2)


def initial_noise(n=20_000, seed=0):
    return SIGMA_MAX * torch.randn(n, 3, generator=torch.Generator().manual_seed(seed), dtype=torch.float64)


def seeded_noise(seed):
    """A noise sampler drawing from its own seeded generator."""
    generator = torch.Generator().manual_seed(seed)
    return lambda x: torch.randn(x.shape, generator=generator, dtype=x.dtype)


def run_sampler(name, x, n_steps):
    sigmas = edm.exponential_schedule(n_steps, 1e-3, SIGMA_MAX, dtype=torch.float64)
    extra = {"noise_sampler": seeded_noise(1)} if name == "euler_ancestral" else {}
    return edm.get_sampler(name)(gaussian_denoiser, x, sigmas, **extra)


# relative std error after 40 steps: first-order error ~ 1/n, ancestral noisier, Heun second order
STD_TOLERANCE = {"ddim": 0.1, "euler": 0.1, "euler_ancestral": 0.2, "heun": 0.03}


@pytest.mark.parametrize("name", sorted(edm.SAMPLERS))
def test_sampler_recovers_gaussian_target(name):
    samples = run_sampler(name, initial_noise(), n_steps=40)
    torch.testing.assert_close(samples.mean(0), MU, atol=0.03, rtol=0.0)
    torch.testing.assert_close(samples.std(0), STD, atol=0.0, rtol=STD_TOLERANCE[name])


@pytest.mark.parametrize(("name", "order"), [("ddim", 1), ("euler", 1), ("heun", 2)])
def test_ode_sampler_convergence_order(name, order):
    """The ODE maps x_sigma_max to x0 with gain s / sqrt(s^2 + sigma_max^2); its error shrinks as n^-order."""
    x = initial_noise(n=4096)
    exact_gain = STD / (STD**2 + SIGMA_MAX**2).sqrt()
    errors = [(run_sampler(name, x, n).std(0) / x.std(0) / exact_gain - 1).abs().max().item() for n in (40, 80)]
    assert errors[0] / errors[1] == pytest.approx(2**order, rel=0.2)


def test_ddim_equals_euler_and_ancestral_with_eta_zero_equals_euler():
    x, sigmas = initial_noise(n=256), edm.karras_schedule(10, 1e-3, SIGMA_MAX, dtype=torch.float64)
    euler = edm.sample_euler(gaussian_denoiser, x, sigmas)
    torch.testing.assert_close(edm.sample_ddim(gaussian_denoiser, x, sigmas), euler)
    torch.testing.assert_close(edm.sample_euler_ancestral(gaussian_denoiser, x, sigmas, eta=0.0), euler)


@pytest.mark.parametrize("name", sorted(edm.SAMPLERS))
def test_single_step_to_zero_returns_the_denoised_estimate(name):
    x = initial_noise(n=16)
    sigmas = torch.tensor([2.0, 0.0], dtype=torch.float64)
    expected = gaussian_denoiser(x, sigmas[:1].expand(16))
    torch.testing.assert_close(edm.get_sampler(name)(gaussian_denoiser, x, sigmas), expected)


def test_ancestral_step_splits_the_variance():
    for eta in (0.0, 0.5, 1.0):
        sigma_down, sigma_up = edm.ancestral_step(10.0, 4.0, eta)
        assert sigma_down**2 + sigma_up**2 == pytest.approx(16.0)
    assert edm.ancestral_step(10.0, 4.0, 0.0) == (4.0, 0.0)
    assert edm.ancestral_step(10.0, 4.0, 1.0)[1] == pytest.approx(math.sqrt(16.0 * (100.0 - 16.0) / 100.0))


def test_ancestral_sampler_is_reproducible_and_seed_dependent():
    x, sigmas = initial_noise(n=64), edm.exponential_schedule(5, 0.01, SIGMA_MAX, dtype=torch.float64)

    def run(seed):
        return edm.sample_euler_ancestral(gaussian_denoiser, x, sigmas, noise_sampler=seeded_noise(seed))

    assert torch.equal(run(0), run(0))
    assert not torch.allclose(run(0), run(1))


def test_sampler_rejects_a_malformed_schedule():
    with pytest.raises(ValueError, match="schedule"):
        edm.sample_euler(gaussian_denoiser, initial_noise(n=4), torch.tensor([1.0], dtype=torch.float64))
