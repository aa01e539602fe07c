"""Langevin-family kernel (MALA/RMH/ULA/GD) and the REINFORCE kernel: correctness on known targets.

Gaussian targets with known moments, acceptance limits, MALA = RMH at zero gradient, jit parity,
NaN safety, gradient clipping, hand-computed GD and REINFORCE steps. XLA compiles dominate the
runtime, so tests share module-level kernels, targets and shapes (500 chains x 2 dims) and compile
at XLA's lowest backend optimisation level (half the compile time; these loops run in milliseconds).
"""

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg

from radium_core import reinforce, samplers

MEAN = jnp.array([1.0, -2.0])
COV = jnp.array([[1.0, 0.5], [0.5, 2.0]])
PRECISION = jnp.linalg.inv(COV)
NUM_CHAINS, NUM_STEPS, BURN_IN = 500, 900, 300
FAST_COMPILE = {"xla_backend_optimization_level": 0}

MALA = samplers.build_kernel(use_gradients=True, use_mh=True)
RMH = samplers.build_kernel(use_gradients=False, use_mh=True)
ULA = samplers.build_kernel(use_gradients=True, use_mh=False)


def gaussian_logdensity(x):
    """(c, 2) -> (c,): log N(x; MEAN, COV) up to a constant."""
    r = x - MEAN
    return -0.5 * jnp.einsum("ci,ij,cj->c", r, PRECISION, r)


def step_keys(key, step, num_chains=NUM_CHAINS):
    return jax.random.split(jax.random.fold_in(key, step), num_chains)


@partial(jax.jit, compiler_options=FAST_COMPILE)
def all_step_keys(key):
    """(NUM_STEPS, NUM_CHAINS, 2): row t equals step_keys(key, t); one compiled PRNG program for all tests."""
    return jax.vmap(lambda step: step_keys(key, step))(jnp.arange(NUM_STEPS))


@partial(jax.jit, static_argnames=("kernel", "logdensity_fn"), compiler_options=FAST_COMPILE)
def _run_chains(kernel, state, logdensity_fn, step_size, keys, stochastic):
    def one_step(state, keys_now):
        state, info = kernel(keys_now, state, logdensity_fn, step_size, stochastic)
        return state, (state.position, info)

    state, (positions, infos) = jax.lax.scan(one_step, state, keys)
    return state, positions, infos


def run_chains(kernel, state, logdensity_fn, step_size, key, stochastic=True):
    """NUM_STEPS kernel steps; returns the final state, positions (T, c, d) and infos (T, c).

    The step keys are computed outside the compiled loop (a PRNG instance costs ~0.3 s of XLA compile).
    """
    return _run_chains(kernel, state, logdensity_fn, step_size, all_step_keys(key), stochastic)


def stationary_draws(key, num_chains=NUM_CHAINS):
    return MEAN + jax.random.normal(key, (num_chains, 2)) @ jnp.linalg.cholesky(COV).T


def moment_errors(samples, mean, cov):
    """samples (T, C, d): |estimate - truth| and standard errors of the mean and second moments.

    Chains are independent, so the spread of per-chain estimates gives an honest standard error
    that includes the within-chain autocorrelation.
    """
    samples = np.asarray(samples, dtype=np.float64)
    num_chains = samples.shape[1]
    chain_means = samples.mean(axis=0)  # (C, d)
    centred = samples - np.asarray(mean)
    chain_second = np.einsum("tci,tcj->cij", centred, centred) / samples.shape[0]  # (C, d, d)
    mean_error = np.abs(chain_means.mean(0) - np.asarray(mean))
    cov_error = np.abs(chain_second.mean(0) - np.asarray(cov))
    mean_se = chain_means.std(axis=0, ddof=1) / np.sqrt(num_chains)
    cov_se = chain_second.std(axis=0, ddof=1) / np.sqrt(num_chains)
    return mean_error, mean_se, cov_error, cov_se


def assert_moments(samples, mean, cov, num_se=4.0, max_se=0.06):
    """Mean and covariance within num_se standard errors; max_se keeps the check sharp enough to fail."""
    mean_error, mean_se, cov_error, cov_se = moment_errors(samples, mean, cov)
    assert np.all(mean_se < max_se) and np.all(cov_se < max_se * 2.0), (mean_se, cov_se)
    np.testing.assert_array_less(mean_error, num_se * mean_se)
    np.testing.assert_array_less(cov_error, num_se * cov_se)


def ula_stationary_covariance(step_size):
    """Exact stationary covariance of ULA on the Gaussian: S = A S A^T + 2h I with A = I - h P."""
    a = np.eye(2) - step_size * np.asarray(PRECISION, np.float64)
    return scipy.linalg.solve_discrete_lyapunov(a, 2.0 * step_size * np.eye(2))


def run_gaussian(kernel, use_gradients, step_size, seed):
    x0 = jax.random.normal(jax.random.PRNGKey(seed), (NUM_CHAINS, 2))
    state = samplers.init(x0, gaussian_logdensity, use_gradients=use_gradients)
    return run_chains(kernel, state, gaussian_logdensity, step_size, jax.random.PRNGKey(seed + 1))


@pytest.mark.parametrize("name, kernel, use_gradients", [("mala", MALA, True), ("rmh", RMH, False)])
def test_mh_kernels_recover_the_gaussian(name, kernel, use_gradients):
    _, positions, infos = run_gaussian(kernel, use_gradients, 0.3, seed=1)
    assert not np.any(np.asarray(infos.is_nan))
    assert 0.3 < float(infos.is_accepted.mean()) < 0.99
    assert_moments(positions[BURN_IN:], MEAN, COV)


def test_ula_matches_its_exact_biased_stationary_law():
    """ULA at h = 0.3 hits its known O(h)-biased covariance; the true one is rejected (the check can fail)."""
    _, positions, infos = run_gaussian(ULA, True, 0.3, seed=3)
    assert np.all(np.asarray(infos.is_accepted))
    ula_cov = ula_stationary_covariance(0.3)
    assert_moments(positions[BURN_IN:], MEAN, ula_cov)
    _, _, cov_error, cov_se = moment_errors(positions[BURN_IN:], MEAN, COV)
    assert np.any(cov_error > 8.0 * cov_se)


@pytest.mark.parametrize("kernel, use_gradients", [(MALA, True), (RMH, False)])
def test_acceptance_limits(kernel, use_gradients):
    state = samplers.init(stationary_draws(jax.random.PRNGKey(5)), gaussian_logdensity, use_gradients=use_gradients)
    _, _, tiny = run_chains(kernel, state, gaussian_logdensity, 1e-5, jax.random.PRNGKey(6))
    _, _, huge = run_chains(kernel, state, gaussian_logdensity, 50.0, jax.random.PRNGKey(6))
    assert float(tiny.acceptance_rate.mean()) > 0.9
    assert float(tiny.is_accepted.mean()) > 0.9
    assert float(huge.acceptance_rate.mean()) < 0.3
    assert float(huge.is_accepted.mean()) < 0.3


def flat_gradient_gaussian(x):
    """The Gaussian's values with a zero gradient."""
    return jax.lax.stop_gradient(gaussian_logdensity(x))


def test_mala_with_zero_gradient_equals_rmh_exactly():
    x0 = jax.random.normal(jax.random.PRNGKey(7), (NUM_CHAINS, 2))
    _, mala_path, mala_info = run_chains(MALA, samplers.init(x0, flat_gradient_gaussian), flat_gradient_gaussian,
                                         0.4, jax.random.PRNGKey(8))
    _, rmh_path, rmh_info = run_chains(RMH, samplers.init(x0, gaussian_logdensity, use_gradients=False),
                                       gaussian_logdensity, 0.4, jax.random.PRNGKey(8))
    np.testing.assert_array_equal(np.asarray(mala_path), np.asarray(rmh_path))
    np.testing.assert_array_equal(np.asarray(mala_info.is_accepted), np.asarray(rmh_info.is_accepted))
    assert 0.2 < float(rmh_info.is_accepted.mean()) < 0.95  # the chains really moved and really rejected


def test_jit_and_no_jit_give_the_same_chain():
    x0 = jax.random.normal(jax.random.PRNGKey(1), (NUM_CHAINS, 2))
    state = samplers.init(x0, gaussian_logdensity)
    key = jax.random.PRNGKey(2)
    _, jit_path, jit_infos = run_chains(MALA, state, gaussian_logdensity, 0.3, key)  # compiled in the moments test
    eager = state
    for step in range(2):
        eager, info = MALA(step_keys(key, step), eager, gaussian_logdensity, 0.3, True)
        np.testing.assert_allclose(np.asarray(eager.position), np.asarray(jit_path[step]), rtol=1e-5, atol=1e-5)
        np.testing.assert_array_equal(np.asarray(info.is_accepted), np.asarray(jit_infos.is_accepted[step]))


def test_chain_draws_do_not_depend_on_the_batch():
    keys = step_keys(jax.random.PRNGKey(14), 0)
    xi, log_u = samplers.chain_noise(keys, 2)
    xi_part, log_u_part = samplers.chain_noise(keys[10:20], 2)
    np.testing.assert_array_equal(np.asarray(xi[10:20]), np.asarray(xi_part))
    np.testing.assert_array_equal(np.asarray(log_u[10:20]), np.asarray(log_u_part))
    u = np.exp(np.asarray(log_u))  # Uniform(0, 1): mean 1/2, sd of the mean sqrt(1/12/500) = 0.013
    assert abs(u.mean() - 0.5) < 0.05 and u.min() > 0.0 and u.max() < 1.0


def nan_target(x):
    """Gaussian centred at (3, 3) that drifts chains into trouble: NaN values for x0 > 1 and
    finite values with NaN gradients for x1 >= 1 (0 * inf from sqrt at 0)."""
    value = -0.5 * jnp.sum((x - 3.0) ** 2, axis=-1) + 0.0 * jnp.sqrt(jnp.maximum(1.0 - x[:, 1], 0.0))
    return jnp.where(x[:, 0] > 1.0, jnp.nan, value)


def nan_start():
    return jax.random.uniform(jax.random.PRNGKey(11), (NUM_CHAINS, 2), minval=-2.0, maxval=0.9)


def assert_nan_safe(final, path, infos, enters_nan_gradients=True):
    """Never in the NaN-value region (x0 > 1); the NaN-gradient region (x1 >= 1) is target mass
    like any other: entered by a noisy chain, those gradient entries zeroed (reference §1.5 step 4)."""
    path = np.asarray(path)
    assert np.all(path[..., 0] <= 1.0)
    if enters_nan_gradients:
        assert np.any(path[..., 1] >= 1.0)
    for leaf in final:
        assert not np.any(np.isnan(np.asarray(leaf)))
    is_nan = np.asarray(infos.is_nan)
    assert is_nan.sum() > 0
    assert not np.any(is_nan & np.asarray(infos.is_accepted))


@pytest.mark.parametrize("stochastic", [True, False], ids=["mala", "gd"])
def test_nan_region_is_never_entered(stochastic):
    x0 = nan_start()
    final, path, infos = run_chains(MALA, samplers.init(x0, nan_target), nan_target, 0.5,
                                    jax.random.PRNGKey(12), stochastic)
    assert_nan_safe(final, path, infos, enters_nan_gradients=stochastic)
    if not stochastic:  # x0 <- 1.5 + x0 / 2 lands in x0 > 1 from x0 > -1: always rejected
        stuck = np.asarray(x0[:, 0] > -1.0)
        np.testing.assert_array_equal(np.asarray(final.position)[stuck], np.asarray(x0)[stuck])


def test_nan_gradients_do_not_bias_the_chain():
    """N(0, I) whose gradient is NaN on half the plane (x0 >= 0): with those entries zeroed the
    Langevin proposal stays MH-corrected, so MALA still puts half its samples there and the mean
    at 0. Rejecting such proposals (as this kernel once did) left x0 >= 0 empty (mean -0.8)."""
    def half_nan_gradient(x):
        value = -0.5 * jnp.sum(x**2, axis=-1)
        return value + 0.0 * jnp.sqrt(jnp.maximum(-x[:, 0], 0.0))  # x0 >= 0: finite, NaN gradient

    x0 = jax.random.normal(jax.random.PRNGKey(21), (NUM_CHAINS, 2))
    _, path, infos = run_chains(MALA, samplers.init(x0, half_nan_gradient), half_nan_gradient, 0.3,
                                jax.random.PRNGKey(22))
    x = np.asarray(path)[NUM_STEPS // 2:, :, 0]
    assert not np.any(np.asarray(infos.is_nan))
    assert abs((x >= 0).mean() - 0.5) < 0.05 and abs(x.mean()) < 0.1


def test_ula_never_accepts_nan():
    x0 = nan_start()
    state = samplers.init(x0, nan_target)
    positions, infos = [], []
    for step in range(5):
        state, info = ULA(step_keys(jax.random.PRNGKey(13), step), state, nan_target, 0.5, True)
        positions.append(state.position)
        infos.append(info)
    assert_nan_safe(state, jnp.stack(positions), jax.tree.map(lambda *x: jnp.stack(x), *infos))


def test_nan_at_init_is_cleaned():
    x0 = jnp.array([[2.0, 0.0], [0.0, 2.0], [0.0, 0.0]])
    state = samplers.init(x0, nan_target)
    np.testing.assert_array_equal(np.asarray(state.logdensity)[:1], [-np.inf])
    assert np.all(np.isfinite(np.asarray(state.logdensity)[1:]))
    assert np.all(np.isfinite(np.asarray(state.logdensity_grad)))


def steep_target(x):
    return 1e6 * jnp.sum(x, axis=-1) - 1e3 * jnp.sum(x**2, axis=-1)


def test_gradient_clipping_relative_to_noise_norm():
    grad_clip = 0.5
    x0 = jnp.zeros((NUM_CHAINS, 2))
    state = samplers.init(x0, steep_target, grad_clip)
    np.testing.assert_allclose(np.linalg.norm(np.asarray(state.logdensity_grad), axis=1),
                               grad_clip * np.sqrt(2.0), rtol=1e-5)  # init threshold: grad_clip * sqrt(d)
    kernel = samplers.build_kernel(True, False, grad_clip)
    keys = step_keys(jax.random.PRNGKey(12), 0)
    new_state, info = kernel(keys, state, steep_target, 1e-4, True)
    xi, _ = samplers.chain_noise(keys, 2)
    limit = grad_clip * np.linalg.norm(np.asarray(xi), axis=1)
    norms = np.linalg.norm(np.asarray(new_state.logdensity_grad), axis=1)
    np.testing.assert_allclose(norms, limit, rtol=1e-5)  # a huge gradient is clipped exactly to the limit
    np.testing.assert_allclose(np.asarray(info.grad_norm), norms, rtol=1e-6)
    true_grad = 1e6 - 2e3 * np.asarray(new_state.position, np.float64)
    cosine = np.sum(true_grad * np.asarray(new_state.logdensity_grad), 1) / (
        np.linalg.norm(true_grad, axis=1) * norms)
    np.testing.assert_allclose(cosine, 1.0, rtol=1e-5)  # clipping keeps the direction
    # a small gradient is left alone
    small = samplers.init(stationary_draws(jax.random.PRNGKey(3)), gaussian_logdensity, grad_clip=1e6)
    unclipped = samplers.init(small.position, gaussian_logdensity)
    np.testing.assert_array_equal(np.asarray(small.logdensity_grad), np.asarray(unclipped.logdensity_grad))


def test_gd_mode_is_deterministic_gradient_ascent():
    x = jax.random.normal(jax.random.PRNGKey(4), (NUM_CHAINS, 2)) * 3.0
    state = samplers.init(x, gaussian_logdensity)
    step_size = 0.1
    expected = np.asarray(x, dtype=np.float64)
    precision, mean = np.asarray(PRECISION, np.float64), np.asarray(MEAN, np.float64)
    for step in range(3):
        state, info = MALA(step_keys(jax.random.PRNGKey(13 + step), step), state, gaussian_logdensity,
                           step_size, False)
        expected = expected + step_size * (-(expected - mean) @ precision)
        np.testing.assert_allclose(np.asarray(state.position), expected, rtol=1e-5, atol=1e-5)
        assert np.all(np.asarray(info.is_accepted)) and np.all(np.asarray(info.acceptance_rate) == 1.0)


def concave_target(x):
    """-|x - 1|^2, NaN beyond x0 > 1.5 (REINFORCE's perturbations reach it near the optimum)."""
    value = -jnp.sum((x - 1.0) ** 2, axis=-1)
    return jnp.where(x[:, 0] > 1.5, jnp.nan, value)


REINFORCE = reinforce.build_kernel(perturbation_stddev=0.3, baseline_update_rate=0.5)


def test_reinforce_ascends_and_is_nan_safe_and_ignores_quench():
    state = reinforce.init(jnp.zeros((NUM_CHAINS, 2)) - 1.0, concave_target)  # logp = -8
    final, path, infos = run_chains(REINFORCE, state, concave_target, 0.5, jax.random.PRNGKey(16))
    assert float(final.logdensity.mean()) > float(state.logdensity.mean()) + 6.0
    assert np.all(np.asarray(path[..., 0]) <= 1.5)
    assert np.asarray(infos.is_nan).sum() > 0
    for leaf in final:
        assert np.all(np.isfinite(np.asarray(leaf)))
    ok = ~np.asarray(infos.is_nan)
    np.testing.assert_array_equal(np.asarray(infos.acceptance_rate), ok.astype(np.float32))
    assert np.all(np.asarray(infos.grad_norm) == 0.0)
    quenched, _, _ = run_chains(REINFORCE, state, concave_target, 0.5, jax.random.PRNGKey(16), False)
    np.testing.assert_array_equal(np.asarray(final.position), np.asarray(quenched.position))


def test_reinforce_one_step_by_hand():
    sigma, beta, step_size = 0.3, 0.25, 0.7
    x0 = 0.5 * jax.random.normal(jax.random.PRNGKey(20), (NUM_CHAINS, 2)) - 1.0
    state = reinforce.init(x0, concave_target)
    f = lambda v: -np.sum((v - 1.0) ** 2, axis=-1)
    x = np.asarray(x0, np.float64)
    np.testing.assert_allclose(np.asarray(state.baseline), f(x), rtol=1e-6)
    keys = step_keys(jax.random.PRNGKey(17), 0)
    new, _ = reinforce.build_kernel(sigma, beta)(keys, state, concave_target, step_size, True)
    eps = sigma * np.stack([np.asarray(jax.random.normal(k, (2,))) for k in keys[:3]])
    np.testing.assert_allclose(np.asarray(reinforce.perturbations(keys[:3], 2, sigma)), eps, rtol=1e-6)
    eps = np.asarray(reinforce.perturbations(keys, 2, sigma), np.float64)
    b = f(x)
    reward = f(x + eps)
    x_new = x + step_size * (reward - b)[:, None] * eps
    rejected = x_new[:, 0] > 1.5  # the step's landing point is NaN: the chain stays, the baseline learns
    assert 0 < rejected.sum() < 10
    x_new[rejected] = x[rejected]
    np.testing.assert_allclose(np.asarray(new.position), x_new, rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(np.asarray(new.baseline), (1 - beta) * b + beta * reward, rtol=1e-5)
    np.testing.assert_allclose(np.asarray(new.logdensity), f(x_new), rtol=1e-4)
