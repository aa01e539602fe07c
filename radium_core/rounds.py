"""RADIUM's rounds (paper Alg. 1): K kernel steps per population per round, repair then predict.

`make_parametric_population_update` is the building block a distributed caller jits once and calls
every round (`make_population_update`: the same with the settings as constants); `make_radium`
chains the rounds into one pure `lax.scan` (tests, theory checks, small runs).
"""

from __future__ import annotations

from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp

from radium_core import adaptation, reinforce, samplers, schedules
from radium_core import keys as keys_lib
from radium_core.logdensity import make_failure_logdensity, make_repair_logdensity
from radium_core.methods import Method

Array = jax.Array


# While adapting, kernels without an MH test keep a move only if MALA would accept it with at
# least this probability (make_parametric_population_update).
WARMUP_KEEP_PROBABILITY = 0.01


class RoundSettings(NamedTuple):
    """Per-population settings of one round (one set for repair, one for predict)."""

    steps_per_round: int  # K kernel steps per round
    step_size: float
    grad_clip: float = float("inf")  # clip relative to the noise norm (samplers.clip_to_norm)
    potential_scale: float = 1.0  # L in -L * elu(...)
    prior_weight: float = 1.0  # w in w * log prior (vision tasks: w = 1 / dp_logprior_scale^2)
    perturbation_stddev: float = 0.1  # REINFORCE sigma
    baseline_update_rate: float = 0.5  # REINFORCE beta
    target_acceptance: float = 0.57  # what step-size adaptation steers toward (while it runs)
    scale: Any = None  # (dim,) diagonal preconditioner s (None: ones), see samplers


class PopulationInfo(NamedTuple):
    """Per-chain diagnostics of one population update over the K steps of a round."""

    acceptance_rate: Array  # (c,) mean over the K steps
    nan_count: Array  # (c,) int32: steps whose proposal was non-finite
    grad_norm: Array  # (c,) stored gradient norm after the last step (0 for REINFORCE / RMH)
    logdensity: Array  # (c,) final log-density under this round's target
    metropolis_probability: Array  # (c,) mean over the K steps of min(1, MH ratio), see StepInfo


class RadiumTrace(NamedTuple):
    """Stacked per-round outputs of `make_radium` (N rounds, n chains per population)."""

    thetas: Array  # (N, n, dt)
    phis: Array  # (N, n, dp)
    theta_logdensity: Array  # (N, n) repair log-density of each theta, against the previous phis
    phi_logdensity: Array  # (N, n) failure log-density of each phi, against the new thetas
    repair_info: PopulationInfo  # leaves (N, n)
    predict_info: PopulationInfo  # leaves (N, n)
    tau: Array  # (N,) tempering factor of each round
    repair_stochastic: Array  # (N,) bool: the repair kernel ran with noise
    predict_stochastic: Array  # (N,) bool
    repaired: Array  # () bool: whether the method updates thetas (for final_policy)


class SamplerNumbers(NamedTuple):
    """The numeric fields of RoundSettings, as a pytree a jitted update can take as an argument:
    then one compile serves every step size, clip, scale and prior weight (scalars or () arrays;
    `scale` a (dim,) array)."""

    step_size: Any
    grad_clip: Any
    potential_scale: Any
    prior_weight: Any
    perturbation_stddev: Any
    baseline_update_rate: Any
    target_acceptance: Any
    scale: Any


def sampler_numbers(settings: RoundSettings, dim: int | None = None) -> SamplerNumbers:
    """settings' numeric fields (a jitted caller passes them as float32 arrays); a None scale
    becomes ones of length `dim` when `dim` is given."""
    numbers = SamplerNumbers(*(getattr(settings, name) for name in SamplerNumbers._fields))
    if numbers.scale is None and dim is not None:
        numbers = numbers._replace(scale=jnp.ones((dim,), jnp.float32))
    return numbers


class ChainTuning(NamedTuple):
    """Each chain's step size and its warm-up adaptation state; every leaf is `(chains,)`.

    While a population adapts, `step_size` follows the dual-averaging iterate step by step;
    afterwards the caller fixes it (`fixed_tuning`), so the chain is a plain MH chain again.
    """

    step_size: Array
    dual_averaging: adaptation.DualAveragingState


def fixed_tuning(step_size: Array) -> ChainTuning:
    """Tuning that holds `step_size: (chains,)` and restarts adaptation from it if asked to."""
    step_size = jnp.asarray(step_size, jnp.float32)
    return ChainTuning(step_size, adaptation.init(step_size))


def make_parametric_population_update(problem: Any, method: Method, steps_per_round: int,
                                      population: int) -> Callable:
    """Build `update(keys, positions, others, tau, stochastic, numbers, tuning, adapt)`.

    The same update as `make_population_update`, with the sampler's numbers an argument rather
    than constants, so a caller that jits it compiles once for all of them (the pipeline does).
    `tuning: ChainTuning` gives each chain's step size (numbers.step_size is not used); with
    `adapt` true (may be traced) every step also moves it by dual averaging toward
    numbers.target_acceptance. Returns `(positions, logdensity, PopulationInfo, ChainTuning)`.
    """
    if population == keys_lib.REPAIR:
        make_logdensity = make_repair_logdensity
    elif population == keys_lib.PREDICT:
        make_logdensity = make_failure_logdensity
    else:
        raise ValueError(f"population must be REPAIR ({keys_lib.REPAIR}) or PREDICT ({keys_lib.PREDICT})")
    if method.kernel not in ("reinforce", "langevin"):
        raise ValueError(f"unknown kernel {method.kernel!r}; allowed: 'langevin', 'reinforce'")

    def update(keys: Array, positions: Array, others: Array, tau, stochastic,
               numbers: SamplerNumbers, tuning: ChainTuning,
               adapt=False) -> tuple[Array, Array, PopulationInfo, ChainTuning]:
        if method.kernel == "reinforce":
            kernel = reinforce.build_kernel(numbers.perturbation_stddev, numbers.baseline_update_rate)
            init_state = reinforce.init
        else:
            kernel = samplers.build_kernel(method.use_gradients, method.use_mh, numbers.grad_clip)

            def init_state(positions, logdensity_fn):
                return samplers.init(positions, logdensity_fn, numbers.grad_clip, method.use_gradients,
                                     numbers.scale)

        logdensity_fn = make_logdensity(problem, others, tau, numbers.potential_scale,
                                        numbers.prior_weight)
        stochastic = jnp.logical_and(stochastic, method.use_noise)
        state = init_state(positions, logdensity_fn)

        def adaptation_probability(keys_now, previous, step_size, info):
            """The acceptance rate the step adapts on: the move's own, except that a noise-free
            gradient move (GD, a quench round) adapts on a MALA proposal from the same state
            (samplers.langevin_probability); computed only while adapting."""
            if method.kernel != "langevin" or not method.use_gradients:
                return info.metropolis_probability
            return jax.lax.cond(
                jnp.logical_and(adapt, ~stochastic),
                lambda: samplers.langevin_probability(keys_now, previous, logdensity_fn,
                                                      step_size, numbers.scale, numbers.grad_clip),
                lambda: info.metropolis_probability)

        def one_step(carry, keys_now):
            state, tuning, accept_sum, probability_sum, nan_count = carry
            previous = state
            state, info = kernel(keys_now, state, logdensity_fn, tuning.step_size, stochastic,
                                 numbers.scale)
            if not method.use_mh:
                # while its step is still being tuned, a kernel without an accept test (GD, ULA,
                # L2C) does not keep a move that MALA would all but refuse: a step far too large
                # would otherwise throw the chain away before adaptation has shrunk it
                keep = jnp.logical_or(~adapt, info.metropolis_probability >= WARMUP_KEEP_PROBABILITY)
                state = jax.tree_util.tree_map(
                    lambda new, old: jnp.where(keep.reshape(keep.shape + (1,) * (new.ndim - 1)), new, old),
                    state, previous)
                info = info._replace(is_accepted=info.is_accepted & keep)
            adapted = adaptation.update(tuning.dual_averaging,
                                        adaptation_probability(keys_now, previous, tuning.step_size, info),
                                        numbers.target_acceptance)
            dual_averaging = jax.tree_util.tree_map(lambda new, old: jnp.where(adapt, new, old),
                                                    adapted, tuning.dual_averaging)
            step_size = jnp.where(adapt, adaptation.step_size(dual_averaging), tuning.step_size)
            # the accept rate counts accepted moves (accepted / steps, as the research code), not mean alpha
            carry = (state, ChainTuning(step_size, dual_averaging),
                     accept_sum + info.is_accepted.astype(accept_sum.dtype),
                     probability_sum + info.metropolis_probability.astype(accept_sum.dtype),
                     nan_count + info.is_nan.astype(jnp.int32))
            return carry, info.grad_norm

        num_chains = positions.shape[0]
        zeros = jnp.zeros(num_chains, positions.dtype)
        carry0 = (state, tuning, zeros, zeros, jnp.zeros(num_chains, jnp.int32))
        (state, tuning, accept_sum, probability_sum, nan_count), grad_norms = jax.lax.scan(
            one_step, carry0, keys_lib.step_keys(keys, steps_per_round))
        grad_norm = grad_norms[-1] if steps_per_round > 0 else zeros
        steps = max(steps_per_round, 1)
        info = PopulationInfo(accept_sum / steps, nan_count, grad_norm, state.logdensity,
                              probability_sum / steps)
        return state.position, state.logdensity, info, tuning

    return update


def make_population_update(problem: Any, method: Method, settings: RoundSettings, population: int) -> Callable:
    """Build `update(keys: (c, 2), positions: (c, d), others: (n, d_other), tau, stochastic)`.

    Returns `(positions (c, d), logdensity (c,), PopulationInfo)`. Re-initialises the sampler
    against this round's target, then runs K steps in a lax.scan. `stochastic` is the caller's
    "not quenched" flag and is AND-ed with `method.use_noise`; tau and stochastic may be traced,
    so one jit of `update` serves every round. Chain i's result depends only on keys[i], positions[i]
    and `others`, so chains can be split across workers freely. settings' numbers are constants
    here; `make_parametric_population_update` takes them as an argument instead.
    """
    update = make_parametric_population_update(problem, method, settings.steps_per_round, population)
    numbers = sampler_numbers(settings)

    def update_with_settings(keys: Array, positions: Array, others: Array, tau, stochastic):
        tuning = fixed_tuning(jnp.full(positions.shape[:1], settings.step_size, jnp.float32))
        positions, logdensity, info, _ = update(keys, positions, others, tau, stochastic, numbers, tuning)
        return positions, logdensity, info

    return update_with_settings


class RoundSchedule(NamedTuple):
    """What changes from round to round: the tempering factor and each population's noise switch."""

    tau: Array  # () tempering factor tau_i
    repair_stochastic: Array  # () bool: repair kernel runs with noise (False: quenched or noise-free method)
    predict_stochastic: Array  # () bool


def round_schedule(method: Method, round_index, num_rounds: int, quench_rounds: int,
                   alpha: float | None) -> RoundSchedule:
    """tau_i and the quench flags of the 1-based round i; the one definition shared by every round loop.

    Repair is quenched if method.quench and i > N - n_q; predict too only if not method.quench_dps_only.
    """
    tau = schedules.tempering(round_index, num_rounds, alpha)
    quenched = jnp.logical_and(method.quench, schedules.is_quench_round(round_index, num_rounds, quench_rounds))
    predict_quenched = jnp.logical_and(quenched, not method.quench_dps_only)
    return RoundSchedule(tau, jnp.logical_and(~quenched, method.use_noise),
                         jnp.logical_and(~predict_quenched, method.use_noise))


def _idle_info(logdensity: Array) -> PopulationInfo:
    """Diagnostics of a population that is not updated this round."""
    zeros = jnp.zeros_like(logdensity)
    return PopulationInfo(zeros, jnp.zeros(logdensity.shape, jnp.int32), zeros, logdensity, zeros)


def make_radium(problem: Any, method: Method, settings_repair: RoundSettings, settings_predict: RoundSettings,
                num_rounds: int, quench_rounds: int, alpha: float | None, seed: int) -> Callable:
    """Build `run(thetas0: (n, dt), phis0: (n, dp)) -> RadiumTrace`: all N rounds as one lax.scan.

    Round i (1-based): round_schedule(...); repair every theta against the current phis (if
    method.repair), then predict every phi against the NEW thetas (if method.predict); chain keys are
    chain_round_keys(seed, population, arange(n), i), so a per-round loop over jitted
    make_population_update calls reproduces this trace.
    """
    repair_update = make_population_update(problem, method, settings_repair, keys_lib.REPAIR)
    predict_update = make_population_update(problem, method, settings_predict, keys_lib.PREDICT)

    rounds = jnp.arange(1, num_rounds + 1)
    # (2, N, 2): per population and round, computed once here; chain indices are folded in by `run`.
    round_keys = jnp.stack([jax.vmap(lambda i, p=population: keys_lib.population_round_key(seed, p, i))(rounds)
                            for population in (keys_lib.REPAIR, keys_lib.PREDICT)])

    def run(thetas0: Array, phis0: Array) -> RadiumTrace:
        num_thetas, num_phis = thetas0.shape[0], phis0.shape[0]
        if num_thetas == num_phis:  # one PRNG call for both populations: (2, N, n, 2)
            repair_keys, predict_keys = keys_lib.chain_keys(round_keys, jnp.arange(num_thetas))
        else:
            repair_keys = keys_lib.chain_keys(round_keys[0], jnp.arange(num_thetas))
            predict_keys = keys_lib.chain_keys(round_keys[1], jnp.arange(num_phis))

        def one_round(carry, round_inputs):
            thetas, phis = carry
            round_index, round_repair_keys, round_predict_keys = round_inputs
            tau, repair_stochastic, predict_stochastic = round_schedule(
                method, round_index, num_rounds, quench_rounds, alpha)

            if method.repair:
                thetas, theta_ld, repair_info = repair_update(round_repair_keys, thetas, phis, tau, repair_stochastic)
            else:
                theta_ld = make_repair_logdensity(problem, phis, tau, settings_repair.potential_scale,
                                                  settings_repair.prior_weight)(thetas)
                repair_info = _idle_info(theta_ld)

            if method.predict:
                phis, phi_ld, predict_info = predict_update(round_predict_keys, phis, thetas, tau, predict_stochastic)
            else:
                phi_ld = make_failure_logdensity(problem, thetas, tau, settings_predict.potential_scale,
                                                 settings_predict.prior_weight)(phis)
                predict_info = _idle_info(phi_ld)

            outputs = (thetas, phis, theta_ld, phi_ld, repair_info, predict_info, tau,
                       repair_stochastic, predict_stochastic)
            return (thetas, phis), outputs

        _, outputs = jax.lax.scan(one_round, (jnp.asarray(thetas0), jnp.asarray(phis0)),
                                  (rounds, repair_keys, predict_keys))
        return RadiumTrace(*outputs, repaired=jnp.asarray(method.repair))

    return run


def select_final_policy(thetas: Array, theta_logdensity: Array, repaired=True) -> Array:
    """The returned policy of a run from its last round: `thetas: (n, dt)`, `theta_logdensity: (n,)`.

    argmax of the repair log-density if the method repairs, else chain 0 (as the research code's scripts).
    """
    index = jnp.where(repaired, jnp.argmax(theta_logdensity), 0)
    return thetas[index]


def final_policy(trace: RadiumTrace) -> Array:
    """`(dt,)`: thetas[-1, argmax(theta_logdensity[-1])] if the method repairs, else thetas[-1, 0]."""
    return select_final_policy(trace.thetas[-1], trace.theta_logdensity[-1], trace.repaired)


def final_failures(trace: RadiumTrace) -> Array:
    """`(n, dp)`: the whole last prediction population, the failures attacking the final policy."""
    return trace.phis[-1]
