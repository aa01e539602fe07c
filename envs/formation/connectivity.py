"""Communication-graph connectivity: link weights from positions, Laplacian, Fiedler value.

Why: the formation cost penalises 1 / lambda_2 (the Laplacian's second-smallest eigenvalue, 0 iff
the weighted graph is disconnected); everything here is smooth so lambda_2 has a gradient.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np


def pair_index(n: int) -> tuple[np.ndarray, np.ndarray]:
    """(i, j) with i < j, row-major: the order of the link-strength parameters."""
    return np.triu_indices(n, k=1)


def symmetric_from_pairs(values, n: int):
    """values: (n (n - 1) / 2,) in pair_index order -> (n, n) symmetric, zero diagonal."""
    i, j = pair_index(n)
    m = jnp.zeros((n, n), values.dtype).at[i, j].set(values)
    return m + m.T


def link_weights(positions, strength_logits, comm_range: float, range_sharpness: float = 20.0,
                 strength_sharpness: float = 4.0):
    """positions: (..., n, 2), strength_logits: (n, n) symmetric -> weights: (..., n, n).

    A_ij = sigmoid(20 (R^2 - |p_i - p_j|^2)) * sigmoid(4 c_ij): in range and the link healthy."""
    diff = positions[..., :, None, :] - positions[..., None, :, :]
    in_range = jax.nn.sigmoid(range_sharpness * (comm_range ** 2 - jnp.sum(diff * diff, -1)))
    return in_range * jax.nn.sigmoid(strength_sharpness * strength_logits)


def laplacian(weights):
    """weights: (..., n, n) symmetric -> D - A: (..., n, n) (the diagonal of A cancels)."""
    return jnp.eye(weights.shape[-1]) * jnp.sum(weights, -1)[..., None] - weights


def fiedler_value(weights):
    """weights: (..., n, n) symmetric -> (...) lambda_2 of the Laplacian via eigvalsh."""
    return jnp.linalg.eigvalsh(laplacian(weights))[..., 1]
