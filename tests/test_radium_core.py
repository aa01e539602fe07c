"""RADIUM building blocks on a tiny toy problem: potentials, population log-densities, schedules,
keys, the population update and the whole loop for every method.

The toy problem (dt = dp = 2) is duck-typed like a task: failure_level, priors and cost_batch.
Compiled loops use XLA's lowest backend optimisation level: compile time dominates these tests.
"""

from dataclasses import dataclass
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from radium_core import keys as keys_lib
from radium_core import logdensity, methods, rounds, schedules
from radium_core.rounds import RoundSettings

FAILURE_LEVEL = 1.0
fast_jit = partial(jax.jit, compiler_options={"xla_backend_optimization_level": 0})


@dataclass(frozen=True)
class ToyProblem:
    """J(theta, phi) = |theta - phi|^2 + 0.1 sin(theta_0 phi_1); standard normal priors."""

    failure_level: float = FAILURE_LEVEL

    def theta_logprior(self, theta):
        return -0.5 * jnp.sum(theta**2)

    def phi_logprior(self, phi):
        return -0.5 * jnp.sum(phi**2)

    def cost_batch(self, theta, phi):
        return jnp.sum((theta - phi) ** 2, axis=-1) + 0.1 * jnp.sin(theta[:, 0] * phi[:, 1])


def toy_cost(theta, phi):
    return float(np.sum((theta - phi) ** 2) + 0.1 * np.sin(theta[0] * phi[1]))


PROBLEM = ToyProblem()


class CountingProblem(ToyProblem):
    """Records the batch size of every cost_batch call."""

    def __init__(self):
        object.__setattr__(self, "calls", [])

    def cost_batch(self, theta, phi):
        self.calls.append(theta.shape[0])
        return super().cost_batch(theta, phi)


def elu(x):
    return x if x > 0 else np.expm1(x)


# --- potentials and log-densities ---------------------------------------------------------------


def test_elu_potentials_at_known_points():
    costs = jnp.array([0.5, 1.0, 2.0])
    np.testing.assert_allclose(logdensity.failure_potential(costs, 1.0, 2.0),
                               [-1.0, 0.0, 2.0 * (1.0 - np.exp(-1.0))], rtol=1e-6)
    np.testing.assert_allclose(logdensity.repair_potential(costs, 1.0, 2.0),
                               [2.0 * (1.0 - np.exp(-0.5)), 0.0, -2.0], rtol=1e-6)


def test_an_infinite_cost_is_no_place_for_a_failure_chain():
    """J = inf would earn the saturated failure bonus L while every repair chain scores -inf
    there (an L2C failure population that left the prior reached such a point on search6v10)."""
    blown_up = jnp.array([jnp.inf, jnp.nan, 3.0])
    assert np.all(np.isneginf(np.asarray(logdensity.failure_potential(blown_up, 1.0, 2.0))[:2]))
    assert np.isneginf(float(logdensity.repair_potential(jnp.inf, 1.0, 2.0)))


def grid():
    thetas = jax.random.normal(jax.random.PRNGKey(0), (3, 2))
    phis = jax.random.normal(jax.random.PRNGKey(1), (4, 2))
    return thetas, phis


def test_population_logdensities_equal_a_hand_loop_over_pairs():
    thetas, phis = grid()
    tau, scale = 0.7, 2.0
    t, p = np.asarray(thetas, np.float64), np.asarray(phis, np.float64)
    repair = [-0.5 * t[i] @ t[i] + tau * np.mean([-scale * elu(toy_cost(t[i], p[j]) - FAILURE_LEVEL)
                                                   for j in range(4)]) for i in range(3)]
    failure = [-0.5 * p[j] @ p[j] + tau * np.mean([-scale * elu(FAILURE_LEVEL - toy_cost(t[i], p[j]))
                                                    for i in range(3)]) for j in range(4)]
    np.testing.assert_allclose(logdensity.make_repair_logdensity(PROBLEM, phis, tau, scale)(thetas), repair,
                               rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(logdensity.make_failure_logdensity(PROBLEM, thetas, tau, scale)(phis), failure,
                               rtol=1e-5, atol=1e-6)
    # tau multiplies the potential only: tau = 0 leaves the prior
    np.testing.assert_allclose(logdensity.make_repair_logdensity(PROBLEM, phis, 0.0, scale)(thetas),
                               -0.5 * np.sum(t**2, 1), rtol=1e-6)


def test_prior_weight_scales_the_prior_only():
    thetas, phis = grid()
    tau, scale, weight = 0.7, 2.0, 5.0
    for make, x, other, prior in ((logdensity.make_repair_logdensity, thetas, phis, PROBLEM.theta_logprior),
                                  (logdensity.make_failure_logdensity, phis, thetas, PROBLEM.phi_logprior)):
        plain = make(PROBLEM, other, tau, scale)(x)
        weighted = make(PROBLEM, other, tau, scale, weight)(x)
        log_prior = jax.vmap(prior)(x)
        np.testing.assert_allclose(weighted - plain, (weight - 1.0) * log_prior, rtol=1e-5, atol=1e-5)


def test_the_grid_is_one_cost_batch_call():
    thetas, phis = grid()
    problem = CountingProblem()
    logdensity.make_repair_logdensity(problem, phis, 1.0, 1.0)(thetas)
    logdensity.make_failure_logdensity(problem, thetas, 1.0, 1.0)(phis)
    assert problem.calls == [12, 12]


@dataclass(frozen=True)
class GridProblem(ToyProblem):
    """A problem with its own cost_grid, which the log-densities must use instead of cost_batch."""

    def cost_batch(self, theta, phi):
        raise AssertionError("cost_batch called although the problem has a cost_grid")

    def cost_grid(self, thetas, phis):
        return jax.lax.map(lambda th: ToyProblem.cost_batch(self, jnp.broadcast_to(th, phis.shape), phis),
                           thetas)


def test_a_problem_with_a_cost_grid_gets_the_same_log_densities_through_it():
    thetas, phis = grid()
    for make, x, other in ((logdensity.make_repair_logdensity, thetas, phis),
                           (logdensity.make_failure_logdensity, phis, thetas)):
        np.testing.assert_allclose(make(GridProblem(), other, 0.7, 2.0)(x), make(PROBLEM, other, 0.7, 2.0)(x),
                                   rtol=1e-6)


@pytest.mark.parametrize("population", ["repair", "failure"])
def test_separable_gradient_of_the_sum_is_the_per_chain_gradient(population):
    thetas, phis = grid()
    if population == "repair":
        fn, x = logdensity.make_repair_logdensity(PROBLEM, phis, 0.8, 3.0), thetas
    else:
        fn, x = logdensity.make_failure_logdensity(PROBLEM, thetas, 0.8, 3.0), phis
    values, grads = logdensity.value_and_grad_per_chain(fn)(x)
    per_chain = fast_jit(jax.vmap(jax.grad(lambda row: fn(row[None])[0])))(x)  # one chain at a time
    np.testing.assert_allclose(np.asarray(grads), np.asarray(per_chain), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(np.asarray(values), np.asarray(fn(x)), rtol=1e-6)


# --- schedules, methods, keys --------------------------------------------------------------------


def test_tempering_and_quench_schedules():
    i = jnp.arange(1, 6)
    np.testing.assert_allclose(schedules.tempering(i, 5, 2.0), 1.0 - np.exp(-2.0 * np.arange(1, 6) / 5), rtol=1e-6)
    np.testing.assert_allclose(schedules.tempering(3, 5, 10.0), 1.0 - np.exp(-6.0), rtol=1e-6)
    np.testing.assert_array_equal(schedules.tempering(i, 5, None), np.ones(5))
    np.testing.assert_array_equal(schedules.tempering(i, 5, 0.0), np.ones(5))
    np.testing.assert_array_equal(schedules.is_quench_round(i, 5, 2), [False, False, False, True, True])
    np.testing.assert_array_equal(schedules.is_quench_round(i, 5, 0), [False] * 5)
    assert bool(schedules.is_quench_round(5, 5, 5)) and bool(schedules.is_quench_round(1, 5, 5))


def test_round_schedule_quench_flags():
    r1 = methods.get_method("r1")
    flags = [rounds.round_schedule(r1, i, 5, 2, None) for i in range(1, 6)]
    assert [bool(f.repair_stochastic) for f in flags] == [True, True, True, False, False]
    assert all(bool(f.predict_stochastic) for f in flags)  # quench_dps_only
    both = rounds.round_schedule(r1._replace(quench_dps_only=False), 5, 5, 2, 3.0)
    assert not bool(both.repair_stochastic) and not bool(both.predict_stochastic)
    np.testing.assert_allclose(both.tau, 1.0 - np.exp(-3.0), rtol=1e-6)
    r0 = rounds.round_schedule(methods.get_method("r0"), 5, 5, 2, None)  # R_0 is never quenched
    assert bool(r0.repair_stochastic) and bool(r0.predict_stochastic)
    gd = rounds.round_schedule(methods.get_method("gd_a"), 1, 5, 0, None)  # GD never has noise
    assert not bool(gd.repair_stochastic) and not bool(gd.predict_stochastic)


def test_method_presets():
    assert set(methods.METHODS) >= {"r1", "r0", "gd_a", "gd_r", "l2c", "ula"}
    r1, r0, gd_a, gd_r, l2c = (methods.get_method(n) for n in ("r1", "r0", "gd_a", "gd_r", "l2c"))
    assert (r1.use_gradients, r1.use_mh, r1.use_noise, r1.quench) == (True, True, True, True)
    assert (r0.use_gradients, r0.use_mh, r0.quench) == (False, True, False)
    assert not gd_a.use_noise and gd_a.predict and gd_a.repair
    assert not gd_r.use_noise and not gd_r.predict and gd_r.repair
    assert l2c.kernel == "reinforce" and r1.kernel == "langevin"
    with pytest.raises(ValueError, match="r1"):
        methods.get_method("mala")


def test_chain_keys_are_placement_independent():
    all_keys = keys_lib.chain_round_keys(3, keys_lib.PREDICT, jnp.arange(10), 7)
    halves = [keys_lib.chain_round_keys(3, keys_lib.PREDICT, jnp.arange(5), 7),
              keys_lib.chain_round_keys(3, keys_lib.PREDICT, jnp.arange(5, 10), 7)]
    assert all_keys.shape == (10, 2) and all_keys.dtype == jnp.uint32
    np.testing.assert_array_equal(np.asarray(all_keys), np.concatenate([np.asarray(h) for h in halves]))
    variants = [keys_lib.chain_round_keys(4, keys_lib.PREDICT, jnp.arange(10), 7),
                keys_lib.chain_round_keys(3, keys_lib.REPAIR, jnp.arange(10), 7),
                keys_lib.chain_round_keys(3, keys_lib.PREDICT, jnp.arange(10), 8)]
    every_key = {tuple(k) for k in np.asarray(jnp.concatenate([all_keys, *variants]))}
    init = keys_lib.init_keys(3)
    every_key |= {tuple(np.asarray(k)) for k in init}
    assert len(every_key) == 40 + 3  # all distinct


# --- population update and the whole loop -------------------------------------------------------

SETTINGS = RoundSettings(steps_per_round=3, step_size=0.05, grad_clip=10.0, potential_scale=2.0)
RADIUM_N, RADIUM_ROUNDS = 4, 4
R1 = methods.get_method("r1")
# Shared compiled updates (XLA compiles dominate the runtime): one jit per population, reused below.
R1_REPAIR = fast_jit(rounds.make_population_update(PROBLEM, R1, SETTINGS, keys_lib.REPAIR))
R1_PREDICT = fast_jit(rounds.make_population_update(PROBLEM, R1, SETTINGS._replace(step_size=0.1), keys_lib.PREDICT))


def test_population_update_splits_across_workers_and_compiles_once():
    thetas = jax.random.normal(jax.random.PRNGKey(2), (2 * RADIUM_N, 2))
    phis = jax.random.normal(jax.random.PRNGKey(3), (RADIUM_N, 2))
    keys = keys_lib.chain_round_keys(0, keys_lib.REPAIR, jnp.arange(2 * RADIUM_N), 1)
    half = RADIUM_N
    whole = R1_REPAIR(keys, thetas, phis, 0.5, True)
    first = R1_REPAIR(keys[:half], thetas[:half], phis, 0.5, True)
    second = R1_REPAIR(keys[half:], thetas[half:], phis, 0.5, True)
    for leaf_whole, leaf_first, leaf_second in zip(jax.tree.leaves(whole), jax.tree.leaves(first),
                                                   jax.tree.leaves(second)):
        np.testing.assert_allclose(np.asarray(leaf_whole), np.concatenate([leaf_first, leaf_second]),
                                   rtol=1e-5, atol=1e-6)
    positions, ld, info = whole
    assert positions.shape == (2 * half, 2) and ld.shape == (2 * half,) and info.nan_count.dtype == jnp.int32
    # the accept rate counts accepted moves (reference: num_accepts / num_steps), not mean alpha
    accepted = np.asarray(info.acceptance_rate) * SETTINGS.steps_per_round
    np.testing.assert_allclose(accepted, np.round(accepted), atol=1e-5)
    assert 0 < accepted.sum() < accepted.size * SETTINGS.steps_per_round  # some taken, some not
    np.testing.assert_array_equal(np.asarray(info.logdensity), np.asarray(ld))
    # a new tau and the quench flag are traced arguments: no new compilation
    compiled = R1_REPAIR._cache_size()
    hotter = R1_REPAIR(keys[:half], thetas[:half], phis, 0.9, True)
    quenched = R1_REPAIR(keys[:half], thetas[:half], phis, 0.5, False)  # the flag alone changes
    assert R1_REPAIR._cache_size() == compiled
    assert not np.allclose(np.asarray(hotter[0]), np.asarray(first[0]))
    assert not np.allclose(np.asarray(quenched[0]), np.asarray(first[0]))
    np.testing.assert_array_equal(np.asarray(quenched[2].acceptance_rate), 1.0)  # noise-free: all taken


@pytest.mark.parametrize("name", ["r1", "l2c"])
def test_the_parametric_update_takes_the_sampler_numbers_as_arguments_and_compiles_once(name):
    """The pipeline's kernels: another step size, clip, scale or prior weight must not recompile,
    and must give what the update with those numbers as constants gives."""
    method = methods.get_method(name)
    update = fast_jit(rounds.make_parametric_population_update(PROBLEM, method, SETTINGS.steps_per_round,
                                                               keys_lib.REPAIR))
    thetas, phis = (jax.random.normal(jax.random.PRNGKey(i), (RADIUM_N, 2)) for i in (8, 9))
    keys = keys_lib.chain_round_keys(0, keys_lib.REPAIR, jnp.arange(RADIUM_N), 1)
    other = SETTINGS._replace(step_size=0.01, grad_clip=float("inf"), potential_scale=5.0, prior_weight=3.0,
                              perturbation_stddev=0.3, baseline_update_rate=0.9)
    results = []
    for settings in (SETTINGS, other):
        numbers = rounds.SamplerNumbers(*(np.float32(v) for v in rounds.sampler_numbers(settings, 2)))
        tuning = rounds.fixed_tuning(np.full(RADIUM_N, settings.step_size, np.float32))
        got = update(keys, thetas, phis, 0.5, True, numbers, tuning, False)[:3]
        want = fast_jit(rounds.make_population_update(PROBLEM, method, settings, keys_lib.REPAIR))(
            keys, thetas, phis, 0.5, True)
        for leaf_got, leaf_want in zip(jax.tree.leaves(got), jax.tree.leaves(want)):
            np.testing.assert_allclose(np.asarray(leaf_got), np.asarray(leaf_want), rtol=1e-5, atol=1e-6)
        results.append(np.asarray(got[0]))
    assert update._cache_size() == 1
    assert not np.allclose(results[0], results[1])


def test_reinforce_update_ignores_the_quench_flag():
    update = fast_jit(rounds.make_population_update(PROBLEM, methods.get_method("l2c"), SETTINGS, keys_lib.PREDICT))
    thetas, phis = (jax.random.normal(jax.random.PRNGKey(i), (RADIUM_N, 2)) for i in (6, 7))
    keys = keys_lib.chain_round_keys(0, keys_lib.PREDICT, jnp.arange(RADIUM_N), 1)
    noisy, quenched = update(keys, phis, thetas, 1.0, True), update(keys, phis, thetas, 1.0, False)
    for a, b in zip(jax.tree.leaves(noisy), jax.tree.leaves(quenched)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert not np.allclose(np.asarray(noisy[0]), np.asarray(phis))
    np.testing.assert_array_equal(np.asarray(noisy[2].grad_norm), 0.0)




def radium_inputs():
    thetas0 = jax.random.normal(jax.random.PRNGKey(4), (RADIUM_N, 2))
    phis0 = jax.random.normal(jax.random.PRNGKey(5), (RADIUM_N, 2))
    return thetas0, phis0


def make_run(name, quench_rounds=2, **replace):
    method = methods.get_method(name)._replace(**replace)
    return rounds.make_radium(PROBLEM, method, SETTINGS, SETTINGS._replace(step_size=0.1), RADIUM_ROUNDS,
                              quench_rounds, alpha=5.0, seed=0)


@pytest.fixture(scope="module")
def traces():
    """Every method's trace, from the compiled loop."""
    thetas0, phis0 = radium_inputs()
    return {name: fast_jit(make_run(name))(thetas0, phis0) for name in methods.METHODS}


@pytest.mark.parametrize("name", sorted(methods.METHODS))
def test_make_radium_runs_every_method(traces, name):
    trace = traces[name]
    n, big_n = RADIUM_N, RADIUM_ROUNDS
    assert trace.thetas.shape == (big_n, n, 2) and trace.phis.shape == (big_n, n, 2)
    assert trace.theta_logdensity.shape == (big_n, n) and trace.phi_logdensity.shape == (big_n, n)
    assert trace.repair_info.acceptance_rate.shape == (big_n, n)
    for leaf in jax.tree.leaves(trace):
        assert np.all(np.isfinite(np.asarray(leaf, dtype=np.float64)))
    np.testing.assert_allclose(trace.tau, 1.0 - np.exp(-5.0 * np.arange(1, 5) / 4), rtol=1e-6)
    method = methods.get_method(name)
    thetas0, phis0 = radium_inputs()
    if method.repair:
        assert not np.allclose(np.asarray(trace.thetas[-1]), np.asarray(thetas0))  # repair moved
    else:  # predict: the policy population stays where it started
        np.testing.assert_array_equal(np.asarray(trace.thetas), np.broadcast_to(thetas0, trace.thetas.shape))
    if method.predict:
        assert not np.allclose(np.asarray(trace.phis[-1]), np.asarray(phis0))
    else:  # gd_r: the initial prior phis stay fixed
        np.testing.assert_array_equal(np.asarray(trace.phis), np.broadcast_to(phis0, trace.phis.shape))
    quench_expected = [True, True, not method.quench, not method.quench]
    if method.use_noise:
        np.testing.assert_array_equal(trace.repair_stochastic, quench_expected)
        np.testing.assert_array_equal(trace.predict_stochastic, [True] * 4)  # quench_dps_only by default
    else:
        assert not np.any(np.asarray(trace.repair_stochastic))
    policy = rounds.final_policy(trace)
    best = int(np.argmax(np.asarray(trace.theta_logdensity[-1]))) if method.repair else 0
    np.testing.assert_array_equal(np.asarray(policy), np.asarray(trace.thetas[-1, best]))
    np.testing.assert_array_equal(np.asarray(rounds.final_failures(trace)), np.asarray(trace.phis[-1]))


def test_jit_run_equals_run_without_jit(traces):
    """L2C: random on both populations and the cheapest loop to compile (r1 parity: the per-round test)."""
    thetas0, phis0 = radium_inputs()
    with jax.disable_jit():  # every scan runs as a Python loop of eager ops
        eager = make_run("l2c")(thetas0, phis0)
    for leaf_jit, leaf_eager in zip(jax.tree.leaves(traces["l2c"]), jax.tree.leaves(eager)):
        np.testing.assert_allclose(np.asarray(leaf_jit), np.asarray(leaf_eager), rtol=1e-5, atol=1e-6)


def test_final_policy_without_repair_is_chain_zero(traces):
    trace = traces["r1"]._replace(repaired=jnp.asarray(False))
    np.testing.assert_array_equal(np.asarray(rounds.final_policy(trace)), np.asarray(trace.thetas[-1, 0]))
    thetas = jnp.arange(6.0).reshape(3, 2)
    np.testing.assert_array_equal(rounds.select_final_policy(thetas, jnp.array([0.0, 5.0, 1.0])), [2.0, 3.0])


def test_a_per_round_loop_of_jitted_updates_reproduces_make_radium(traces):
    """The distributed pipeline's loop: jit(update) once per population, chain_round_keys every round."""
    method, repair, predict = R1, R1_REPAIR, R1_PREDICT
    thetas, phis = radium_inputs()
    compiled = repair._cache_size(), predict._cache_size()
    chains = jnp.arange(RADIUM_N)
    trace = traces["r1"]
    for i in range(1, RADIUM_ROUNDS + 1):
        schedule = rounds.round_schedule(method, i, RADIUM_ROUNDS, 2, 5.0)
        thetas, theta_ld, _ = repair(keys_lib.chain_round_keys(0, keys_lib.REPAIR, chains, i), thetas, phis,
                                     schedule.tau, schedule.repair_stochastic)
        phis, phi_ld, _ = predict(keys_lib.chain_round_keys(0, keys_lib.PREDICT, chains, i), phis, thetas,
                                  schedule.tau, schedule.predict_stochastic)
        for got, want in ((thetas, trace.thetas), (phis, trace.phis), (theta_ld, trace.theta_logdensity),
                          (phi_ld, trace.phi_logdensity)):
            np.testing.assert_allclose(np.asarray(got), np.asarray(want[i - 1]), rtol=1e-5, atol=1e-5)
    assert repair._cache_size() <= compiled[0] + 1 and predict._cache_size() <= compiled[1] + 1  # one per shape


@pytest.mark.parametrize("name", ["gd_a", "l2c"])
def test_kernels_without_an_accept_test_keep_no_wild_move_while_adapting(name):
    """A step far too large: while adapting, GD and L2C keep only moves MALA would not refuse
    outright (the chain stays put and the step shrinks); with the step fixed, they take it."""
    method = methods.get_method(name)
    update = fast_jit(rounds.make_parametric_population_update(PROBLEM, method, 3, keys_lib.REPAIR))
    thetas, phis = (jax.random.normal(jax.random.PRNGKey(i), (RADIUM_N, 2)) for i in (8, 9))
    keys = keys_lib.chain_round_keys(0, keys_lib.REPAIR, jnp.arange(RADIUM_N), 1)
    numbers = rounds.SamplerNumbers(*(np.float32(v) for v in rounds.sampler_numbers(SETTINGS, 2)))
    huge = rounds.fixed_tuning(np.full(RADIUM_N, 1e4, np.float32))
    adapted, _, info, tuning = update(keys, thetas, phis, 1.0, True, numbers, huge, True)
    fixed, *_ = update(keys, thetas, phis, 1.0, True, numbers, huge, False)
    assert np.abs(np.asarray(adapted) - np.asarray(thetas)).max() < 1e2
    assert np.abs(np.asarray(fixed) - np.asarray(thetas)).max() > 1e2
    assert np.all(np.asarray(tuning.step_size) < 1e4)
    assert rounds.WARMUP_KEEP_PROBABILITY == 0.01
