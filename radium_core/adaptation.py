"""Step-size adaptation by dual averaging (Nesterov; Hoffman and Gelman's NUTS, Alg. 5).

Each chain keeps its own dual-averaging state and nudges log(step) after every step toward a
target acceptance probability; the averaged iterate is the step kept once warm-up ends, so the
chain that follows is an ordinary Metropolis-Hastings chain with a fixed step.

    state = init(initial_step_size)                               # (chains,)
    state = update(state, acceptance_probability, target=0.57)    # after each warm-up step
    step = state.step_size                                        # the step to use next
    kept = final_step_size(state)                                 # (chains,) after warm-up
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

Array = jax.Array

# Hoffman and Gelman's constants, as in Stan and blackjax: shrinkage, stabilisation, averaging.
GAMMA = 0.05
T0 = 10.0
KAPPA = 0.75


class DualAveragingState(NamedTuple):
    """Per-chain dual-averaging state; every leaf has shape (chains,)."""

    log_step_size: Array  # x_t, the iterate: log of the step used next
    log_step_size_avg: Array  # x-bar_t, the averaged iterate: log of the step kept after warm-up
    error_avg: Array  # H-bar_t, running mean of (target - acceptance)
    count: Array  # t, the number of updates so far
    shrink_to: Array  # mu = log(10 * initial step): where the iterate is pulled at first


def init(initial_step_size: Array) -> DualAveragingState:
    """Start every chain at its `initial_step_size: (chains,)`."""
    log_step = jnp.log(jnp.asarray(initial_step_size, jnp.float32))
    zeros = jnp.zeros_like(log_step)
    return DualAveragingState(log_step, log_step, zeros, zeros, log_step + jnp.log(10.0))


def update(state: DualAveragingState, acceptance_probability: Array, target) -> DualAveragingState:
    """One dual-averaging step from each chain's acceptance probability `(chains,)` in [0, 1].

    A non-finite probability counts as 0 (a proposal that could not be evaluated was too far).
    """
    alpha = jnp.where(jnp.isfinite(acceptance_probability), acceptance_probability, 0.0)
    count = state.count + 1.0
    weight = 1.0 / (count + T0)
    error_avg = (1.0 - weight) * state.error_avg + weight * (target - alpha)
    log_step = state.shrink_to - jnp.sqrt(count) / GAMMA * error_avg
    averaging = count ** (-KAPPA)
    log_step_avg = averaging * log_step + (1.0 - averaging) * state.log_step_size_avg
    return DualAveragingState(log_step, log_step_avg, error_avg, count, state.shrink_to)


def step_size(state: DualAveragingState) -> Array:
    """`(chains,)`: the step size each chain uses for its next warm-up step."""
    return jnp.exp(state.log_step_size)


def final_step_size(state: DualAveragingState) -> Array:
    """`(chains,)`: the averaged iterate, the step each chain keeps once warm-up ends."""
    return jnp.exp(state.log_step_size_avg)
