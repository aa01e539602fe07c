"""Deterministic PRNG keys for RADIUM, derived from (seed, purpose, population, round, chain).

Each chain's key comes from `fold_in`s of its own indices only, so a run gives the same result
however the chains are split across workers, batches or devices.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

Array = jax.Array

REPAIR = 0  # population id of the repair chains (policies theta)
PREDICT = 1  # population id of the prediction chains (environments phi)

_CHAIN_STREAM = 0  # fold_in tags under the seed's root key: keep chain keys and init keys apart
_INIT_STREAM = 1


class InitKeys(NamedTuple):
    """Keys for everything drawn once per run (raw `(2,) uint32` keys)."""

    init_theta: Array  # initial policies (repair chains' start)
    init_phi: Array  # initial failures (prediction chains' start, prior draws)
    test_set: Array  # the i.i.d. prior test set of phis


def init_keys(seed: int) -> InitKeys:
    """The run's one-off keys, independent of every chain key of the same seed."""
    root = jax.random.fold_in(jax.random.PRNGKey(seed), _INIT_STREAM)
    return InitKeys(*(jax.random.fold_in(root, tag) for tag in range(3)))


def population_round_key(seed: int, population: int, round_index) -> Array:
    """One `(2,) uint32` key for (seed, population, 1-based round); chain keys fold the chain index into it."""
    root = jax.random.fold_in(jax.random.PRNGKey(seed), _CHAIN_STREAM)
    return jax.random.fold_in(jax.random.fold_in(root, population), round_index)


def chain_keys(round_key: Array, chain_indices: Array) -> Array:
    """Keys `(..., c, 2)` of chains `chain_indices: (c,)` from `round_key: (..., 2)` (leading axes kept)."""
    chain_indices = jnp.asarray(chain_indices, dtype=jnp.uint32)
    fold = jax.vmap(jax.random.fold_in, in_axes=(None, 0))
    for _ in range(round_key.ndim - 1):
        fold = jax.vmap(fold, in_axes=(0, None))
    return fold(round_key, chain_indices)


def chain_round_keys(seed: int, population: int, chain_indices: Array, round_index) -> Array:
    """Keys `(c, 2) uint32` of chains `chain_indices: (c,)` of `population` for the 1-based `round_index`.

    key = fold_in(fold_in(fold_in(fold_in(PRNGKey(seed), chain stream), population), round), chain):
    a chain's key depends on nothing but these four numbers.
    """
    return chain_keys(population_round_key(seed, population, round_index), chain_indices)


def step_keys(round_keys: Array, num_steps: int) -> Array:
    """Keys `(num_steps, c, 2)` of the kernel steps of a round, split from each chain's round key `(c, 2)`.

    Chain i's step keys depend only on round_keys[i]; one PRNG call for all steps keeps compiles short.
    """
    per_chain = jax.vmap(lambda key: jax.random.split(key, num_steps))(round_keys)  # (c, K, 2)
    return jnp.swapaxes(per_chain, 0, 1)
