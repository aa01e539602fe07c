"""Round schedules of RADIUM: the tempering factor tau_i and the quench rounds.

Tempering (paper Alg. 1) eases the chains from the prior into the posterior; quenching turns
the noise off in the last rounds so MALA ends as plain gradient ascent.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

Array = jax.Array


def tempering(round_index, num_rounds: int, alpha: float | None) -> Array:
    """tau_i = 1 - exp(-alpha * i / N) for the 1-based round i; alpha None or 0 turns tempering off (tau = 1).

    Vectorised: `round_index` may be a scalar or an array of rounds (and may be traced).
    """
    rounds = jnp.asarray(round_index, dtype=jnp.float32)
    if alpha is None:
        return jnp.ones_like(rounds)
    alpha = jnp.asarray(alpha, dtype=jnp.float32)
    tau = 1.0 - jnp.exp(-alpha * rounds / num_rounds)
    return jnp.where(alpha == 0, jnp.ones_like(rounds), tau)


def is_quench_round(round_index, num_rounds: int, quench_rounds: int) -> Array:
    """True in the last `quench_rounds` rounds: i > N - n_q for the 1-based round i (vectorised)."""
    return jnp.asarray(round_index) > num_rounds - quench_rounds
