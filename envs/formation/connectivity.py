"""Communication-graph connectivity: link weights from positions, Laplacian, Fiedler value.

Why: the formation cost penalises 1 / lambda_2 (the Laplacian's second-smallest eigenvalue, 0 iff
the weighted graph is disconnected); everything here is smooth so lambda_2 has a gradient.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np


JACOBI_MAX_NODES = 6  # Jacobi below/at this size (faster than LAPACK there), eigvalsh above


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


# Parallel-ordered Jacobi sweeps for an m x m block (m = n - 1): the off-diagonal mass shrinks
# quadratically, so a few sweeps reach float32 round-off (checked against float64 eigvalsh in
# tests/test_fiedler.py); one spare sweep each.
def _sweeps(m: int) -> int:
    return 0 if m <= 1 else 2 if m <= 2 else 5 if m <= 4 else 6 if m <= 9 else 8


@functools.lru_cache(maxsize=None)
def _ones_complement_basis(n: int) -> np.ndarray:
    """(n, n - 1) orthonormal basis of the complement of the all-ones vector (Helmert), float64."""
    q = np.zeros((n, n - 1))
    for k in range(1, n):
        q[:k, k - 1] = 1.0
        q[k, k - 1] = -k
        q[:, k - 1] /= np.sqrt(k * (k + 1))
    return q


@functools.lru_cache(maxsize=None)
def _round_robin(m: int) -> tuple[np.ndarray, np.ndarray]:
    """Round-robin rounds of disjoint (p, q) pairs covering all pairs once a sweep:
    partner (rounds, m) (an idle index is its own partner) and sign (rounds, m): +1 at p < q,
    -1 at q, 0 idle."""
    size = m + m % 2
    order = list(range(size))
    partner, sign = [], []
    for _ in range(size - 1):
        part, sg = np.arange(m), np.zeros(m)
        for k in range(size // 2):
            p, q = sorted((order[k], order[size - 1 - k]))
            if q < m:
                part[p], part[q], sg[p], sg[q] = q, p, 1.0, -1.0
        partner.append(part)
        sign.append(sg)
        order = [order[0], order[-1]] + order[1:-1]
    return np.stack(partner), np.stack(sign)


def _jacobi(a, vectors: bool):
    """a: (..., m, m) symmetric -> (eigenvalues (..., m), eigenvectors (..., m, m) or None).

    Jacobi in plain jnp with the batch last ((m, m, batch) arrays): each round rotates m / 2
    disjoint (p, q) planes at once (rows, then columns, by a round-robin table's permutation),
    one round per fori_loop step so the program stays small. A zero off-diagonal entry gives
    the identity rotation (no division by zero, no NaN)."""
    m, batch = a.shape[-1], a.shape[:-2]
    x = jnp.moveaxis(a.reshape((-1, m, m)), 0, -1)                 # (m, m, B)
    v = jnp.broadcast_to(jnp.eye(m, dtype=a.dtype)[..., None], x.shape) if vectors else None
    idx = jnp.arange(m)
    if m <= 1:
        return x[idx, idx].T.reshape(batch + (m,)), (v.T.reshape(batch + (m, m)) if vectors else None)
    partner_np, sign_np = _round_robin(m)
    rounds = partner_np.shape[0]
    partners, signs = jnp.asarray(partner_np), jnp.asarray(sign_np, a.dtype)
    keeps = jnp.asarray(1.0 - np.eye(m)[:, partner_np].transpose(1, 0, 2)
                        * np.abs(sign_np)[:, :, None], a.dtype)    # (rounds, m, m): 0 at (p, q)

    def step(i, carry):
        x, v = carry
        r = i % rounds
        perm, sg = partners[r], signs[r][:, None]                    # (m,), (m, 1)
        diag = x[idx, idx]                                           # (m, B)
        apq = x[idx, perm] * jnp.abs(sg)
        d = sg * (diag[perm] - diag)
        denom = jnp.abs(d) + jnp.sqrt(d * d + 4.0 * apq * apq)
        t = jnp.where(d >= 0, 2.0, -2.0) * apq / jnp.where(denom > 0, denom, 1.0)
        c = jax.lax.rsqrt(1.0 + t * t)
        s = -sg * t * c                                              # -s at p, +s at q
        x = c[:, None] * x + s[:, None] * x[perm]                    # rows
        x = (c[None] * x + s[None] * x[:, perm]) * keeps[r][..., None]  # columns; (p, q) -> 0
        if vectors:
            v = c[None] * v + s[None] * v[:, perm]
        return x, v

    x, v = jax.lax.fori_loop(0, _sweeps(m) * rounds, step, (x, v))
    eigenvalues = jnp.moveaxis(x[idx, idx], -1, 0).reshape(batch + (m,))
    if not vectors:
        return eigenvalues, None
    return eigenvalues, jnp.moveaxis(v, -1, 0).reshape(batch + (m, m))


@jax.custom_jvp
def _lambda_min(a):
    """a: (..., m, m) symmetric -> (...) smallest eigenvalue; d lambda = u^T da u."""
    return jnp.min(_jacobi(a, vectors=False)[0], -1)


@_lambda_min.defjvp
def _lambda_min_jvp(primals, tangents):
    (a,), (da,) = primals, tangents
    eigenvalues, vectors = _jacobi(a, vectors=True)
    k = jnp.argmin(eigenvalues, -1)
    u = jnp.take_along_axis(vectors, k[..., None, None], -1)[..., 0]        # (..., m) unit
    return (jnp.take_along_axis(eigenvalues, k[..., None], -1)[..., 0],
            jnp.einsum("...i,...ij,...j->...", u, da, u))


def fiedler_value(weights):
    """weights: (..., n, n) symmetric -> (...) lambda_2 of the Laplacian, n >= 2.

    lambda_2 = lambda_min(Q^T L Q) for an orthonormal basis Q of 1-perp (L 1 = 0), found by
    Jacobi rotations in plain jnp: no LAPACK custom call, whose thread-pool blocking deadlocks two
    concurrent batched eighs in one process. Gradient d lambda_2 = v_2^T dL v_2 (custom_jvp).
    Float32 round-off accurate; a disconnected graph gives lambda_2 ~ 0, ties are no problem.
    Above JACOBI_MAX_NODES nodes LAPACK's eigvalsh is faster (formation10: Jacobi measured 9x
    slower, benchmarks/bench_fiedler.py); the coordinator then keeps evaluation and in-process
    kernels apart (PolicyEvaluator.blocks_xla_pool), which avoids the deadlock."""
    n = weights.shape[-1]
    if n < 2:
        raise ValueError(f"lambda_2 needs n >= 2 nodes, got {n}")
    if n > JACOBI_MAX_NODES:
        return jnp.linalg.eigvalsh(laplacian(weights))[..., 1]
    q = jnp.asarray(_ones_complement_basis(n), weights.dtype)
    lap = laplacian(weights)
    m = jnp.einsum("ia,...ij,jb->...ab", q, lap, q)
    return _lambda_min(0.5 * (m + jnp.swapaxes(m, -1, -2)))
