"""Numerical check of the paper's Theorem 2 (thm:joint): the stationary policy marginal of RADIUM.

Setting of the theorem: population n = 1, ReLU potentials (scale 1, tau = 1), each conditional
sampled (nearly) exactly, so Alg. 1 is a two-stage Gibbs sampler with conditionals
    p(phi | theta) ∝ p_phi0(phi) exp(-[J* - J(theta, phi)]_+)      (failure posterior)
    p(theta | phi) ∝ p_theta0(theta) exp(-[J(theta, phi) - J*]_+)  (repair posterior).
1-D toy: theta, phi ~ N(0, 1) a priori, J = c * theta * phi + theta + phi.

RESULT (see docs/theory.md for the derivation and the measured numbers):
  * The ratio p(phi|theta) / p(theta|phi) ∝ e^{J(theta, phi)} * (function of theta) * (function of phi)
    (because [x]_+ - [-x]_+ = x), so the two conditionals are compatible, i.e. a joint density with
    both as conditionals exists, iff J is additively separable, J = a(theta) + b(phi).
  * The implementation is a correct Gibbs sampler: 4000 independent n = 1 loops run with the
    project's MALA kernel (`radium_core.samplers`) match the exact stationary theta-marginal of the
    Gibbs chain (leading left eigenvector of the grid transfer matrix, by power iteration), KS p > 0.01.
  * Separable J (c = 0): the proof's intermediate formula
        f(theta) ∝ p_theta0(theta) E_phi[e^{-[J* - J]_+}] / E_phi[e^{J - J*}]      ("deriv")
    equals the exact marginal. The theorem's printed formula (eq:marginal, with a true conditional
    expectation E[e^{J-J*} | J <= J*]) does not: the derivation's step E[X] = E[X|A] + E[1|not A]
    drops the weight P(A); the samples reject it at alpha = 0.01.
  * Non-separable J (c = 2): the conditionals are incompatible, Hammersley-Clifford does not apply,
    and every version of the formula (printed, "deriv", and H-C with the repair normaliser
    Z_R(phi) kept) is far (TV ~ 0.26-0.28) from the true stationary marginal; the samples reject
    them (KS p < 1e-128). The theorem is wrong (for non-separable J), not the implementation.
Negative controls (not run here): one MALA step per round, or ULA without the MH test, are
rejected against the exact Gibbs law (p = 6e-4 and 3e-34), so the sample test has power.
Numbers: `.venv/bin/python tests/test_theorem2.py`.
"""

from __future__ import annotations

from functools import lru_cache, partial

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

from radium_core import keys as keys_lib
from radium_core import samplers

ALPHA = 0.01  # significance level of every KS test
FAILURE_LEVEL = 1.0  # J*
SEPARABLE, COUPLED = 0.0, 2.0  # coefficient c of theta * phi in J
NUM_LOOPS = 4000  # independent RADIUM loops (population n = 1 each); one final theta per loop
NUM_ROUNDS = 10  # rounds per loop (the exact Gibbs theta-chain contracts by ~0.12 per round)
STEPS_PER_ROUND = 10  # K MALA steps per conditional per round (K = 8 already unbiased at 16000 loops)
STEP_SIZE = 0.5  # MALA step: proposal N(x + eps * grad, 2 eps)
GRID = np.linspace(-7.0, 7.0, 701)
FAST_COMPILE = {"xla_backend_optimization_level": 0}

MALA = samplers.build_kernel(use_gradients=True, use_mh=True)


# --------------------------------------------------------------------------------------------
# Exact densities on a grid (numpy, float64, trapezoid quadrature)
# --------------------------------------------------------------------------------------------

def cost(theta, phi, coupling):
    """The toy cost J(theta, phi) = c * theta * phi + theta + phi (works for numpy and jax)."""
    return coupling * theta * phi + theta + phi


def _weights(x):
    w = np.full(x.shape, x[1] - x[0])
    w[0] *= 0.5
    w[-1] *= 0.5
    return w


@lru_cache(maxsize=None)
def grid_densities(coupling, num_points=701, failure_level=FAILURE_LEVEL):
    """Densities of theta on an equispaced grid over [-7, 7] (each normalised), keyed by name.

    printed: p0 (E[e^{J-J*} | J <= J*] + P[J > J*]) / E[e^{J-J*}]  (eq:marginal, true conditional)
    deriv:   p0 E[e^{-[J*-J]_+}] / E[e^{J-J*}]                      (proof, line 2 of the integration)
    hc:      p0 E[e^{-[J*-J]_+}] / E_phi[Z_R(phi) e^{J-J*}]          (Hammersley-Clifford done in full)
    gibbs:   stationary theta-marginal of the exact two-stage Gibbs chain (transfer-matrix power iteration)
    after_rounds: law of theta after NUM_ROUNDS exact Gibbs rounds started from the priors (as Alg. 1)
    Expectations are over phi ~ p_phi0 = N(0, 1); p0 = p_theta0 = N(0, 1).
    """
    grid = np.linspace(-7.0, 7.0, num_points)
    w = _weights(grid)
    prior = stats.norm.pdf(grid)
    costs = cost(grid[:, None], grid[None, :], coupling)  # [i, j] = J(theta_i, phi_j)
    failure_lik = np.exp(-np.maximum(failure_level - costs, 0.0))
    repair_lik = np.exp(-np.maximum(costs - failure_level, 0.0))
    measure = prior * w  # p_0(x_j) dx on the grid (same prior for theta and phi)
    exp_excess = (np.exp(costs - failure_level) * measure).sum(1)  # E_phi[e^{J-J*}]
    z_failure = (failure_lik * measure).sum(1)  # E_phi[e^{-[J*-J]_+}]
    p_fail = ((costs > failure_level) * measure).sum(1)  # P_phi[J > J*]
    cond_safe = ((costs <= failure_level) * np.exp(costs - failure_level) * measure).sum(1) / (1.0 - p_fail)
    z_repair = (repair_lik * measure[:, None]).sum(0)  # Z_R(phi_j) = E_theta[e^{-[J-J*]_+}]

    # Exact Gibbs kernels as grid transition matrices: P[i, j] = P(phi_j | theta_i), Q[j, k] = P(theta_k | phi_j)
    p_phi_given_theta = failure_lik * measure[None, :] / z_failure[:, None]
    p_theta_given_phi = (repair_lik * measure[:, None] / z_repair[None, :]).T

    def one_round(theta_mass):  # theta-chain kernel K = P Q applied to a row vector of masses
        return (theta_mass @ p_phi_given_theta) @ p_theta_given_phi

    mass = measure / measure.sum() @ p_theta_given_phi  # theta_1: repair against phi_0 ~ prior
    for _ in range(NUM_ROUNDS - 1):
        mass = one_round(mass)
    after_rounds = mass
    for _ in range(1000):
        new = one_round(mass)
        converged = np.abs(new - mass).sum() < 1e-15
        mass = new
        if converged:
            break

    out = {
        "printed": prior * (cond_safe + p_fail) / exp_excess,
        "deriv": prior * z_failure / exp_excess,
        "hc": prior * z_failure / (np.exp(costs - failure_level) * (z_repair * measure)[None, :]).sum(1),
        "gibbs": mass / w,
        "after_rounds": after_rounds / w,
    }
    return {k: v / (v * w).sum() for k, v in out.items()}


def total_variation(a, b, grid=GRID):
    return 0.5 * float((np.abs(a - b) * _weights(grid)).sum())


def grid_cdf(density, grid=GRID):
    """CDF callable from a grid density (cumulative trapezoid, linear interpolation)."""
    cumulative = np.concatenate([[0.0], np.cumsum(0.5 * (density[1:] + density[:-1]) * np.diff(grid))])
    cumulative /= cumulative[-1]
    return lambda x: np.interp(x, grid, cumulative)


# --------------------------------------------------------------------------------------------
# The RADIUM loop with the project's sampler (n = 1, ReLU, scale 1, tau = 1)
# --------------------------------------------------------------------------------------------

def repair_logdensity(phis, coupling):
    """(c, 1) -> (c,): log p_theta0(theta) - mean_j [J(theta, phi_j) - J*]_+ against phis (n, 1)."""
    def fn(thetas):
        costs = cost(thetas[:, :1], phis[:, 0][None, :], coupling)  # (c, n)
        return -0.5 * thetas[:, 0] ** 2 - jnp.maximum(costs - FAILURE_LEVEL, 0.0).mean(axis=1)
    return fn


def failure_logdensity(thetas, coupling):
    """(c, 1) -> (c,): log p_phi0(phi) - mean_j [J* - J(theta_j, phi)]_+ against thetas (n, 1)."""
    def fn(phis):
        costs = cost(thetas[:, 0][None, :], phis[:, :1], coupling)  # (c, n)
        return -0.5 * phis[:, 0] ** 2 - jnp.maximum(FAILURE_LEVEL - costs, 0.0).mean(axis=1)
    return fn


def sample_conditional(round_keys, positions, logdensity_fn):
    """One population update as in rounds.make_population_update: re-init, then K MALA steps."""
    state = samplers.init(positions, logdensity_fn)

    def one_step(state, keys_now):
        state, info = MALA(keys_now, state, logdensity_fn, STEP_SIZE, True)
        return state, info.acceptance_rate

    state, acceptance = jax.lax.scan(one_step, state, keys_lib.step_keys(round_keys, STEPS_PER_ROUND))
    return state.position, acceptance.mean()


def radium_loop(loop_key, coupling):
    """One n = 1 RADIUM loop: priors, then NUM_ROUNDS of (repair theta | phi, predict phi | theta)."""
    init_key, round_key = jax.random.split(loop_key)
    theta, phi = jax.random.normal(init_key, (2, 1, 1))  # (n=1, dim=1) each, prior draws
    # keys (NUM_ROUNDS, 2 populations, n=1, 2)
    keys = jax.random.split(round_key, NUM_ROUNDS * 2).reshape(NUM_ROUNDS, 2, 1, 2)

    def one_round(carry, round_keys):
        theta, phi = carry
        theta, acc_r = sample_conditional(round_keys[0], theta, repair_logdensity(phi, coupling))
        phi, acc_p = sample_conditional(round_keys[1], phi, failure_logdensity(theta, coupling))
        return (theta, phi), (acc_r, acc_p)

    (theta, phi), acceptance = jax.lax.scan(one_round, (theta, phi), keys)
    return theta[0, 0], jnp.stack(acceptance).mean()


@partial(jax.jit, compiler_options=FAST_COMPILE)
def run_loops(loop_keys, coupling):
    """Final theta of each independent loop (vmapped over loops), and mean MALA acceptance."""
    thetas, acceptance = jax.vmap(radium_loop, in_axes=(0, None))(loop_keys, coupling)
    return thetas, acceptance.mean()


_LOOP_KEYS = jax.random.split(jax.random.PRNGKey(20261214), NUM_LOOPS)
_CACHE: dict = {}


def samples(coupling):
    """Final thetas of NUM_LOOPS independent loops for this J (fixed keys, cached per module)."""
    if coupling not in _CACHE:
        thetas, acceptance = run_loops(_LOOP_KEYS, jnp.float32(coupling))
        _CACHE[coupling] = (np.asarray(thetas, dtype=np.float64), float(acceptance))
    return _CACHE[coupling]


def ks_pvalue(coupling, which):
    densities = grid_densities(coupling)
    thetas, _ = samples(coupling)
    return stats.kstest(thetas, grid_cdf(densities[which]))


# --------------------------------------------------------------------------------------------
# Tests
# --------------------------------------------------------------------------------------------

def test_quadrature_is_accurate():
    """Grid error (351 vs 701 points) is far below every discrepancy asserted below."""
    coarse = np.linspace(-7.0, 7.0, 351)
    for coupling in (SEPARABLE, COUPLED):
        fine, rough = grid_densities(coupling), grid_densities(coupling, num_points=351)
        for name in fine:
            assert total_variation(np.interp(coarse, GRID, fine[name]), rough[name], coarse) < 1e-3, name


@pytest.mark.parametrize("coupling", [SEPARABLE, COUPLED])
def test_gibbs_chain_reaches_stationarity(coupling):
    """After NUM_ROUNDS exact Gibbs rounds from the priors the theta-law is the stationary one."""
    densities = grid_densities(coupling)
    assert total_variation(densities["after_rounds"], densities["gibbs"]) < 1e-6


@pytest.mark.parametrize("coupling", [SEPARABLE, COUPLED])
def test_samples_match_exact_gibbs_marginal(coupling):
    """The implementation (project MALA, n = 1, many rounds) samples the exact Gibbs stationary law."""
    _, acceptance = samples(coupling)
    assert 0.5 < acceptance < 1.0
    assert ks_pvalue(coupling, "gibbs").pvalue > ALPHA


def test_separable_formula_matches_gibbs_and_samples():
    """J separable: the conditionals are compatible and the proof's formula is the exact marginal."""
    densities = grid_densities(SEPARABLE)
    assert total_variation(densities["deriv"], densities["gibbs"]) < 1e-6
    assert total_variation(densities["hc"], densities["gibbs"]) < 1e-6
    assert ks_pvalue(SEPARABLE, "deriv").pvalue > ALPHA


def test_separable_printed_formula_is_wrong():
    """Even for separable J the printed eq. (marginal) (true conditional expectation) is not the law."""
    densities = grid_densities(SEPARABLE)
    assert total_variation(densities["printed"], densities["gibbs"]) > 0.03
    assert ks_pvalue(SEPARABLE, "printed").pvalue < ALPHA


def test_nonseparable_theorem_fails():
    """J non-separable: no version of the formula is the stationary marginal; the samples reject all."""
    densities = grid_densities(COUPLED)
    for name in ("printed", "deriv", "hc"):
        assert total_variation(densities[name], densities["gibbs"]) > 0.2, name
        assert ks_pvalue(COUPLED, name).pvalue < ALPHA, name


def test_compatibility_condition():
    """log p(phi|theta) - log p(theta|phi) = J + a(theta) + b(phi): a joint exists iff J is separable.

    Double-centring a matrix M[i, j] removes exactly the a(theta_i) + b(phi_j) part, so the normalised
    grid conditionals' log-ratio, double-centred, must equal double-centred J (zero iff separable).
    """
    def double_centre(m):
        return m - m.mean(0, keepdims=True) - m.mean(1, keepdims=True) + m.mean()

    g = np.linspace(-3.0, 3.0, 61)
    prior = stats.norm.pdf(g)
    for coupling, separable in ((SEPARABLE, True), (COUPLED, False)):
        costs = cost(g[:, None], g[None, :], coupling)
        p_phi_given_theta = prior[None, :] * np.exp(-np.maximum(FAILURE_LEVEL - costs, 0.0))
        p_phi_given_theta /= p_phi_given_theta.sum(1, keepdims=True)
        p_theta_given_phi = prior[:, None] * np.exp(-np.maximum(costs - FAILURE_LEVEL, 0.0))
        p_theta_given_phi /= p_theta_given_phi.sum(0, keepdims=True)
        residual = double_centre(np.log(p_phi_given_theta) - np.log(p_theta_given_phi))
        np.testing.assert_allclose(residual, double_centre(costs), atol=1e-9)
        assert (np.abs(residual).max() < 1e-9) == separable


if __name__ == "__main__":  # print the numbers quoted in docs/theory.md
    import time

    for coupling in (SEPARABLE, COUPLED):
        start = time.perf_counter()
        thetas, acceptance = samples(coupling)
        elapsed = time.perf_counter() - start
        densities = grid_densities(coupling)
        rough = grid_densities(coupling, num_points=351)
        quad = max(total_variation(np.interp(GRID[::2], GRID, densities[k]), rough[k], GRID[::2]) for k in rough)
        print(f"c = {coupling}: {thetas.size} samples in {elapsed:.1f} s, MALA acceptance {acceptance:.3f}, "
              f"quadrature TV error {quad:.1e}, "
              f"TV(after {NUM_ROUNDS} rounds, gibbs) {total_variation(densities['after_rounds'], densities['gibbs']):.1e}")
        for name in ("printed", "deriv", "hc"):
            print(f"  TV({name}, gibbs) = {total_variation(densities[name], densities['gibbs']):.4f}")
        for name in ("gibbs", "printed", "deriv", "hc"):
            res = ks_pvalue(coupling, name)
            print(f"  KS samples vs {name}: D = {res.statistic:.4f}, p = {res.pvalue:.3g}")
