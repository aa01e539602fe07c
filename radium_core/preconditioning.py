"""Fixed diagonal preconditioners: one scale per block of coordinates (a network layer, a named
block of a task's parameters), so that one step size fits blocks of very different magnitudes.

The scale is held fixed for a whole run, so a preconditioned MALA or RMH chain stays exact.
"""

from __future__ import annotations

from typing import Sequence

import jax
import jax.numpy as jnp

Array = jax.Array


def block_scale(reference: Array, block_sizes: Sequence[int]) -> Array:
    """`(dim,)`: each block's spread in `reference: (n, dim)`, repeated over its coordinates.

    The spread is the root-mean-square over the block of the per-coordinate standard deviation
    across the n rows (prior draws). Where the rows agree (one trained policy repeated), it is the
    block's root-mean-square value instead; a block that is zero either way (biases trained to 0)
    takes the median of the other blocks' scales, and all-zero references give ones.
    """
    reference = jnp.atleast_2d(jnp.asarray(reference, jnp.float32))
    spread, size = [], []
    start = 0
    for n in block_sizes:
        block = reference[:, start:start + n]
        std = jnp.sqrt(jnp.mean(jnp.var(block, axis=0)))
        rms = jnp.sqrt(jnp.mean(block**2))
        spread.append(jnp.where(std > 0, std, rms))
        size.append(n)
        start += n
    if start != reference.shape[-1]:
        raise ValueError(f"block sizes add up to {start}, the reference has {reference.shape[-1]} coordinates")
    spread = jnp.stack(spread)
    positive = spread > 0
    fallback = jnp.where(jnp.any(positive),
                         jnp.nanmedian(jnp.where(positive, spread, jnp.nan)), 1.0)
    spread = jnp.where(positive, spread, fallback)
    return jnp.repeat(spread, jnp.asarray(size), total_repeat_length=start)
