"""REINFORCE (score-function) ascent with a moving baseline: the L2C baseline's kernel.

L2C ("learning to collide") searches with black-box policy-gradient steps; the research code
uses this one kernel for both populations, so quenching has no effect on it.

    state = init(position, logdensity_fn)                      # position: (chains, dim)
    kernel = build_kernel(perturbation_stddev=0.1, baseline_update_rate=0.5)
    state, info = kernel(keys, state, logdensity_fn, step_size, stochastic, scale)   # stochastic ignored

Per chain and step: eps ~ N(0, sigma^2 diag(s^2)), l = logp(x + eps), A = l - b,
x <- x + step * A * eps, b <- (1 - beta) b + beta l, logdensity = logp(new x) (a second
evaluation). No division by sigma^2. `scale` s (`(dim,)`, None: ones) is the preconditioner.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp

from radium_core.logdensity import PopulationLogdensity
from radium_core.samplers import StepInfo

Array = jax.Array


class ReinforceState(NamedTuple):
    """A population of REINFORCE chains with their moving reward baselines."""

    position: Array  # (chains, dim)
    logdensity: Array  # (chains,)
    baseline: Array  # (chains,)


def perturbations(keys: Array, dim: int, stddev) -> Array:
    """Each chain's perturbation `eps: (chains, dim)` ~ N(0, stddev^2 I), drawn from its own key."""
    return stddev * jax.vmap(lambda key: jax.random.normal(key, (dim,)))(keys)


def init(position: Array, logdensity_fn: PopulationLogdensity) -> ReinforceState:
    """Start chains at `position: (c, d)` with baseline b = logp(x0).

    A non-finite logp(x0) is stored as -inf, which also means "no baseline yet": the first finite
    reward then sets the baseline (advantage 0, so the chain does not move on that step).
    """
    position = jnp.asarray(position)
    logdensity = logdensity_fn(position)
    logdensity = jnp.where(jnp.isfinite(logdensity), logdensity, -jnp.inf)
    return ReinforceState(position, logdensity, logdensity)


def build_kernel(perturbation_stddev: float = 0.1, baseline_update_rate: float = 0.5) -> Callable:
    """Build `kernel(keys, state, logdensity_fn, step_size, stochastic) -> (ReinforceState, StepInfo)`.

    NaN-safe: a non-finite reward or new log-density leaves the chain (position, log-density)
    where it was and sets is_nan; the baseline, a running mean of observed rewards, still takes
    a finite reward. acceptance_rate is 1 (0 on a NaN step) and grad_norm is 0.
    """

    def kernel(keys: Array, state: ReinforceState, logdensity_fn: PopulationLogdensity,
               step_size, stochastic=True, scale: Array | None = None) -> tuple[ReinforceState, StepInfo]:
        del stochastic  # L2C has no noise switch: quench rounds do not change it
        position = state.position
        eps = perturbations(keys, position.shape[-1], perturbation_stddev)
        if scale is not None:
            eps = jnp.asarray(scale, position.dtype) * eps
        step_size = jnp.broadcast_to(jnp.asarray(step_size, position.dtype), position.shape[:1])
        reward = logdensity_fn(position + eps)  # (c,)
        has_baseline = jnp.isfinite(state.baseline)
        baseline = jnp.where(has_baseline, state.baseline, reward)
        advantage = reward - baseline
        new_position = position + step_size[:, None] * advantage[:, None] * eps
        new_baseline = (1.0 - baseline_update_rate) * baseline + baseline_update_rate * reward
        new_logdensity = logdensity_fn(new_position)

        is_nan = ~(jnp.isfinite(reward) & jnp.isfinite(new_logdensity)
                   & jnp.all(jnp.isfinite(new_position), axis=-1))
        ok = ~is_nan
        new_state = ReinforceState(
            position=jnp.where(ok[:, None], new_position, position),
            logdensity=jnp.where(ok, new_logdensity, state.logdensity),
            baseline=jnp.where(jnp.isfinite(reward), new_baseline, state.baseline),
        )
        # the Metropolis probability of the move as a symmetric proposal: adaptation steers it
        gain = jnp.where(ok, new_logdensity - state.logdensity, -jnp.inf)
        gain = jnp.where(jnp.isnan(gain), jnp.inf, gain)  # from -inf (no baseline yet): an uphill move
        info = StepInfo(acceptance_rate=ok.astype(position.dtype), is_accepted=ok, is_nan=is_nan,
                        grad_norm=jnp.zeros_like(new_logdensity),
                        metropolis_probability=jnp.exp(jnp.minimum(gain, 0.0)))
        return new_state, info

    return kernel
