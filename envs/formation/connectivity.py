"""Communication-graph connectivity: link weights from positions, Laplacian, Fiedler value.

Why: the formation cost penalises 1 / lambda_2 (the Laplacian's second-smallest eigenvalue, 0 iff
the weighted graph is disconnected); everything here is smooth so lambda_2 has a gradient.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from envs.formation.tridiagonal import smallest_eigenvalue
from envs.smooth import pairwise_square_distance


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
    distance2 = pairwise_square_distance(positions, positions)
    in_range = jax.nn.sigmoid(range_sharpness * (comm_range ** 2 - distance2))
    return in_range * jax.nn.sigmoid(strength_sharpness * strength_logits)


def laplacian(weights):
    """weights: (..., n, n) symmetric -> D - A: (..., n, n) (the diagonal of A cancels)."""
    return jnp.eye(weights.shape[-1]) * jnp.sum(weights, -1)[..., None] - weights


@functools.lru_cache(maxsize=None)
def _ones_complement_basis(n: int) -> np.ndarray:
    """(n, n - 1) orthonormal basis of the complement of the all-ones vector (Helmert), float64."""
    q = np.zeros((n, n - 1))
    for k in range(1, n):
        q[:k, k - 1] = 1.0
        q[k, k - 1] = -k
        q[:, k - 1] /= np.sqrt(k * (k + 1))
    return q


def fiedler_value(weights):
    """weights: (..., n, n) symmetric -> (...) lambda_2 of the Laplacian, n >= 2.

    lambda_2 = lambda_min(Q^T L Q) for an orthonormal basis Q of 1-perp (L 1 = 0), by Householder
    tridiagonalisation and bisection in plain jnp (envs.formation.tridiagonal): float32 round-off
    accurate, a disconnected graph gives lambda_2 ~ 0, ties are no problem, and no LAPACK custom
    call (two concurrent batched eighs deadlock XLA's thread pool; LAPACK was also 3-9x slower
    for these sizes, benchmarks/results/fiedler.json). Gradient d lambda_2 = v_2^T dL v_2."""
    n = weights.shape[-1]
    if n < 2:
        raise ValueError(f"lambda_2 needs n >= 2 nodes, got {n}")
    q = jnp.asarray(_ones_complement_basis(n), weights.dtype)
    m = jnp.einsum("ia,...ij,jb->...ab", q, laplacian(weights), q)
    return smallest_eigenvalue(0.5 * (m + jnp.swapaxes(m, -1, -2)))
