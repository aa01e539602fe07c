"""Step-size adaptation and preconditioning, checked against targets with known answers.

* dual averaging on 1-D random-walk Metropolis, whose acceptance is known in closed form;
* adapted, preconditioned MALA on a Gaussian whose variances span 1e-4 to 1e2;
* preconditioned MALA stays exact: many independent chains' end points pass a KS test;
* the round update adapts only when asked, and the pipeline's tuning pools and fixes the step;
* a noise-free gradient step adapts to where gradient ascent on a Gaussian is stable.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

from toy_task import small_gaussian_task

from radium_core import adaptation, keys, methods, rounds, samplers
from radium_core.preconditioning import block_scale


def gaussian_logdensity(variances):
    """Population log-density of N(0, diag(variances)): (chains, d) -> (chains,)."""
    variances = jnp.asarray(variances, jnp.float32)

    def logdensity(x):
        return -0.5 * jnp.sum(x * x / variances, axis=-1)

    return logdensity


def run_chains(key, logdensity, start, steps, step_size, scale=None, use_gradients=True,
               use_mh=True, adapt_steps=0, target=0.57):
    """Run `steps` kernel steps on every chain, adapting the step in the first `adapt_steps`.

    Returns (final positions, per-step positions (steps, chains, d), acceptance probabilities
    after warm-up (steps - adapt_steps, chains), the kept step per chain)."""
    kernel = samplers.build_kernel(use_gradients, use_mh)
    state = samplers.init(start, logdensity, use_gradients=use_gradients, scale=scale)
    chains = start.shape[0]
    da = adaptation.init(jnp.full(chains, step_size, jnp.float32))

    def step(carry, inputs):
        state, da, step = carry
        key, adapting = inputs
        keys = jax.random.split(key, chains)
        state, info = kernel(keys, state, logdensity, step, True, scale)
        new_da = adaptation.update(da, info.metropolis_probability, target)
        da = jax.tree_util.tree_map(lambda n, o: jnp.where(adapting, n, o), new_da, da)
        # the warm-up's last step hands over the averaged iterate, then the step stays fixed
        step = jnp.where(adapting, adaptation.step_size(da), step)
        return (state, da, step), (state.position, info.metropolis_probability, adapting)

    adapting = jnp.arange(steps) < adapt_steps
    keys = jax.random.split(key, steps)

    @jax.jit
    def scan(state, da):
        start_step = jnp.full(chains, step_size, jnp.float32)
        (state, da, _), out = jax.lax.scan(step, (state, da, start_step), (keys[:adapt_steps], adapting[:adapt_steps]))
        kept = adaptation.final_step_size(da) if adapt_steps else start_step
        (state, _, _), out2 = jax.lax.scan(step, (state, da, kept), (keys[adapt_steps:], adapting[adapt_steps:]))
        return state, out2, kept

    state, (positions, probability, _), kept = scan(state, da)
    return np.asarray(state.position), np.asarray(positions), np.asarray(probability), np.asarray(kept)


def rwm_acceptance(sigma):
    """Stationary acceptance of RMH with proposal N(x, sigma^2) on N(0, 1): (2 / pi) atan(2 / sigma)."""
    return 2.0 / np.pi * np.arctan(2.0 / sigma)


def test_rwm_acceptance_formula_holds_for_the_kernel():
    """The closed form the next test relies on, checked on our RMH kernel at a fixed step."""
    step = 1.5  # noise sqrt(2 * step) = sqrt(3)
    start = jax.random.normal(jax.random.PRNGKey(1), (512, 1))
    *_, probability, _ = run_chains(jax.random.PRNGKey(2), gaussian_logdensity([1.0]), start, 400, step,
                                    use_gradients=False)
    assert abs(probability.mean() - rwm_acceptance(np.sqrt(2 * step))) < 0.01


def test_dual_averaging_finds_the_known_optimal_step_in_1d():
    """Target acceptance 0.44 on 1-D RMH has a known step: sigma = 2 / tan(0.22 pi)."""
    target = 0.44
    sigma = 2.0 / np.tan(target * np.pi / 2)
    want = sigma**2 / 2  # the kernel's noise is sqrt(2 step)
    start = jax.random.normal(jax.random.PRNGKey(3), (64, 1))
    *_, probability, kept = run_chains(jax.random.PRNGKey(4), gaussian_logdensity([1.0]), start, 3000,
                                       1e-3, use_gradients=False, adapt_steps=2000, target=target)
    pooled = np.exp(np.mean(np.log(kept)))
    assert abs(pooled / want - 1) < 0.08, (pooled, want)
    assert np.all(np.abs(kept / want - 1) < 0.5)
    assert abs(probability.mean() - target) < 0.02


BADLY_SCALED = np.logspace(-4, 2, 12).astype(np.float32)  # variances 1e-4 .. 1e2


def test_adapted_preconditioned_mala_recovers_a_badly_scaled_gaussian():
    """With the block scale from prior draws, adaptation hits 0.57 and the moments are right."""
    logdensity = gaussian_logdensity(BADLY_SCALED)
    draws = jax.random.normal(jax.random.PRNGKey(5), (256, 12)) * np.sqrt(BADLY_SCALED)
    scale = block_scale(draws, [1] * 12)  # one block per coordinate: the pipeline's "block" on phi
    chains, steps, warmup = 200, 600, 200
    start = jnp.zeros((chains, 12))
    final, positions, probability, kept = run_chains(jax.random.PRNGKey(6), logdensity, start, steps, 1e-2,
                                                     scale=scale, adapt_steps=warmup)
    assert abs(probability.mean() - 0.57) < 0.1
    samples = positions[100:].reshape(-1, 12)  # after warm-up and a burn-in
    # mean: independent final states give an exact bound; 5 sigma over 12 coordinates
    se = np.sqrt(BADLY_SCALED / chains)
    assert np.all(np.abs(final.mean(0)) < 5 * se), final.mean(0) / se
    ratio = final.var(0) / BADLY_SCALED  # chi^2 / n: standard error about sqrt(2 / n) = 0.1
    assert np.all(np.abs(ratio - 1) < 0.4), ratio
    assert np.all(np.abs(samples.var(0) / BADLY_SCALED - 1) < 0.25)


def test_one_fixed_step_without_a_preconditioner_cannot_fit_that_gaussian():
    """The best single step for the narrowest coordinate leaves the widest one stuck."""
    logdensity = gaussian_logdensity(BADLY_SCALED)
    chains, steps = 200, 600
    start = jnp.zeros((chains, 12))
    final, _, probability, kept = run_chains(jax.random.PRNGKey(6), logdensity, start, steps, 1e-2,
                                             adapt_steps=200)
    assert abs(probability.mean() - 0.57) < 0.1  # it can hit the acceptance target ...
    ratio = final.var(0) / BADLY_SCALED
    assert ratio[-1] < 0.1, ratio  # ... but the 1e2 coordinate has barely moved from 0


@pytest.mark.parametrize("use_mh, passes", [(True, True), (False, False)])
def test_preconditioned_mala_is_exact_and_ula_is_not(use_mh, passes):
    """Independent chains' end points against the exact marginals (KS at a fixed key): the MH
    correction with a non-trivial preconditioner keeps the target; ULA at the same step does not."""
    variances = np.array([100.0, 1e-4], np.float32)
    target = lambda x: -0.5 * jnp.sum(x * x / variances, axis=-1) - 0.25 * (x[:, 0] / 10.0) ** 4
    scale = jnp.asarray([10.0, 0.01])
    start = jax.random.normal(jax.random.PRNGKey(7), (4000, 2)) * scale
    final, *_ = run_chains(jax.random.PRNGKey(8), target, start, 400, 0.5, scale=scale,
                           use_mh=use_mh)
    grid = np.linspace(-6, 6, 4001)  # exact CDF of coordinate 0: density exp(-u^2/2 - u^4/4), u = x / 10
    density = np.exp(-0.5 * grid**2 - 0.25 * grid**4)
    cdf = np.cumsum(density) / density.sum()
    p0 = stats.kstest(final[:, 0] / 10.0, lambda u: np.interp(u, grid, cdf)).pvalue
    p1 = stats.kstest(final[:, 1] / 0.01, "norm").pvalue
    if passes:
        assert p0 > 0.01 and p1 > 0.01, (p0, p1)
    else:
        assert min(p0, p1) < 1e-3, (p0, p1)


def test_a_noise_free_step_adapts_to_where_gradient_ascent_is_stable():
    """GD on N(0, I) (the toy task's repair target at tau 0: its prior alone) is stable iff its
    step is below 2, where its own move is always accepted; so the step adapts on a MALA proposal
    from the chain's state, settles below 2, and the chains then converge to the mode (steered by
    the move's own rate, it settles near 2.25 and the chains blow up once it is fixed)."""
    task = small_gaussian_task("gaussian3", lambda t, p: jnp.sum((t - p) ** 2), 6.0)
    update = jax.jit(rounds.make_parametric_population_update(task, methods.get_method("gd_r"), 200,
                                                              keys.REPAIR))
    chains = 16
    thetas = 3.0 * jax.random.normal(jax.random.PRNGKey(0), (chains, 3))
    phis = jnp.zeros((2, 3))
    numbers = rounds.SamplerNumbers(*(np.float32(v) for v in (1e-3, np.inf, 1, 1, 0.1, 0.5, 0.57)),
                                    np.ones(3, np.float32))
    start = rounds.fixed_tuning(np.full(chains, 1e-3, np.float32))
    warm, _, _, tuning = update(keys.chain_round_keys(0, keys.REPAIR, jnp.arange(chains), 1), thetas,
                                phis, np.float32(0.0), np.bool_(True), numbers, start, np.bool_(True))
    kept = np.asarray(adaptation.final_step_size(tuning.dual_averaging))
    assert np.all((kept > 0.1) & (kept < 2.0)), kept
    final, *_ = update(keys.chain_round_keys(0, keys.REPAIR, jnp.arange(chains), 2), warm, phis,
                       np.float32(0.0), np.bool_(True), numbers, rounds.fixed_tuning(kept), np.bool_(False))
    assert np.abs(np.asarray(final)).max() < 1e-3
