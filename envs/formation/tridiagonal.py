"""The smallest eigenvalue of many small symmetric matrices, in plain jnp: Householder
tridiagonalisation, Sturm-count bisection, and inverse iteration for the gradient's eigenvector.

Why: formation10's cost needs lambda_2 of 601 Laplacians per rollout. LAPACK's batched eigvalsh
pays a per-matrix call (about 50 us for 10 x 10 here) and two concurrent batched calls deadlock
XLA's thread pool; this does a few thousand vectorised flops per matrix (batch last) instead.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

BISECTION_SPARE_STEPS = 4  # halvings beyond the mantissa width (the interval starts near the scale)
INVERSE_ITERATIONS = 2


def _matvec(a, x):
    """a: (r, c, B), x: (c, B) -> (r, B). A sum of c slices: XLA:CPU reduces over a middle axis
    much more slowly than it adds slices (benchmarks/results/fiedler.json: the whole lambda_2 timed)."""
    return sum(a[:, j] * x[j] for j in range(a.shape[1]))


def tridiagonalize(a):
    """a: (m, m, B) symmetric, batch last -> (d (m, B), e (m - 1, B), reflectors) with
    a = Q T Q^T, T the tridiagonal of diagonal d and off-diagonal e, Q = H_0 ... H_{m-3} and
    H_k = I - 2 v_k v_k^T acting on rows k + 1.. (reflectors: the unit v_k, (m - k - 1, B) each)."""
    m = a.shape[0]
    tiny = jnp.finfo(a.dtype).tiny
    d, e, reflectors, block = [], [], [], a
    for _ in range(m - 2):
        x = block[1:, 0]                                               # (r, B), r = m - k - 1
        norm = jnp.sqrt(jnp.sum(x * x, 0))
        alpha = -jnp.where(x[0] >= 0, 1.0, -1.0).astype(a.dtype) * norm
        v = x.at[0].add(-alpha)                                        # H x = alpha e_1
        v_norm2 = jnp.sum(v * v, 0)
        v = v * jnp.where(v_norm2 > tiny, jax.lax.rsqrt(jnp.maximum(v_norm2, tiny)), 0.0)
        rest = block[1:, 1:]                                           # (r, r, B)
        p = _matvec(rest, v)
        w = 2.0 * p - 2.0 * jnp.sum(v * p, 0) * v
        d.append(block[0, 0])
        e.append(alpha)
        reflectors.append(v)
        block = rest - v[:, None] * w[None] - w[:, None] * v[None]    # H rest H
    if m >= 2:
        d += [block[0, 0], block[1, 1]]
        e.append(block[1, 0])
    else:
        d.append(block[0, 0])
    return jnp.stack(d), (jnp.stack(e) if e else jnp.zeros((0,) + a.shape[2:], a.dtype)), reflectors


def apply_reflectors(reflectors, y):
    """Q y for Q = H_0 ... H_{m-3} of `tridiagonalize`: y (m, B) -> (m, B)."""
    for k in reversed(range(len(reflectors))):
        v = reflectors[k]
        tail = y[k + 1:]
        y = y.at[k + 1:].set(tail - 2.0 * jnp.sum(v * tail, 0) * v)
    return y


def _pivot_floor(d, e):
    """The smallest pivot magnitude used: round-off of the matrix's scale (LAPACK's pivmin idea)."""
    scale = jnp.max(jnp.abs(d), 0) + (jnp.max(jnp.abs(e), 0) if e.shape[0] else 0.0)
    return jnp.maximum(jnp.finfo(d.dtype).eps * scale, jnp.finfo(d.dtype).tiny)


def count_below(d, e, x, pivot_floor):
    """The number of eigenvalues of T(d, e) below x: (B,) (Sturm sequence of the LDL^T pivots)."""
    count = jnp.zeros(x.shape, jnp.int32)
    pivot = None
    for i in range(d.shape[0]):
        pivot = d[i] - x if i == 0 else d[i] - x - e[i - 1] ** 2 / pivot
        pivot = jnp.where(jnp.abs(pivot) < pivot_floor, -pivot_floor, pivot)
        count = count + (pivot < 0)
    return count


def smallest_tridiagonal_eigenvalue(d, e):
    """d: (m, B), e: (m - 1, B) -> (B,) the smallest eigenvalue of T, by bisection between the
    Gershgorin bound and min(d) (a Rayleigh quotient, so an upper bound)."""
    floor = _pivot_floor(d, e)
    radius = jnp.zeros_like(d)
    if e.shape[0]:
        radius = radius.at[:-1].add(jnp.abs(e)).at[1:].add(jnp.abs(e))
    low = jnp.min(d - radius, 0) - floor
    high = jnp.min(d, 0) + floor

    def halve(_, bounds):
        low, high = bounds
        mid = 0.5 * (low + high)
        below = count_below(d, e, mid, floor) >= 1
        return jnp.where(below, low, mid), jnp.where(below, mid, high)

    steps = jnp.finfo(d.dtype).nmant + 1 + BISECTION_SPARE_STEPS   # float32: 28, float64: 57
    low, high = jax.lax.fori_loop(0, steps, halve, (low, high))
    return 0.5 * (low + high)


def tridiagonal_eigenvector(d, e, shift):
    """A unit eigenvector (m, B) of T(d, e) for the eigenvalue `shift` (B,): inverse iteration,
    solving (T - shift I) y = b by Gaussian elimination with partial pivoting (LAPACK gttrf/gttrs),
    pivots below round-off replaced by round-off so that a singular shift cannot divide by zero."""
    m = d.shape[0]
    floor = _pivot_floor(d, e)
    start = np.random.default_rng(0).uniform(0.5, 1.5, m)
    y = jnp.broadcast_to(jnp.asarray(start, d.dtype)[:, None], d.shape)
    # factor: U's diagonal, first and second super-diagonals; L's multipliers and the row swaps
    diag = [d[i] - shift for i in range(m)]
    sup = [e[i] for i in range(m - 1)]
    sup2 = [jnp.zeros_like(shift) for _ in range(max(m - 2, 0))]
    mult, swap = [], []
    for i in range(m - 1):
        s = jnp.abs(diag[i]) < jnp.abs(e[i])
        pivot = jnp.where(s, e[i], diag[i])
        other = jnp.where(s, diag[i], e[i])
        pivot_safe = jnp.where(jnp.abs(pivot) < floor, floor, pivot)
        f = other / pivot_safe
        nxt_diag, nxt_sup = diag[i + 1], (sup[i + 1] if i + 1 < m - 1 else None)
        # no swap: rows stay; swap: row i <- row i + 1
        new_sup_i = jnp.where(s, nxt_diag, sup[i])
        new_diag_next = jnp.where(s, sup[i] - f * nxt_diag, nxt_diag - f * sup[i])
        if nxt_sup is not None:
            sup2[i] = jnp.where(s, nxt_sup, 0.0)
            sup[i + 1] = jnp.where(s, -f * nxt_sup, nxt_sup)
        diag[i], sup[i], diag[i + 1] = pivot, new_sup_i, new_diag_next
        mult.append(f)
        swap.append(s)
    diag = [jnp.where(jnp.abs(p) < floor, floor, p) for p in diag]

    def solve(b):
        b = list(b)
        for i in range(m - 1):
            bi, bn = b[i], b[i + 1]
            b[i] = jnp.where(swap[i], bn, bi)
            b[i + 1] = jnp.where(swap[i], bi, bn) - mult[i] * b[i]
        x = [None] * m
        for i in reversed(range(m)):
            r = b[i]
            if i + 1 < m:
                r = r - sup[i] * x[i + 1]
            if i + 2 < m:
                r = r - sup2[i] * x[i + 2]
            x[i] = r / diag[i]
        x = jnp.stack(x)
        return x * jax.lax.rsqrt(jnp.maximum(jnp.sum(x * x, 0), jnp.finfo(d.dtype).tiny))

    for _ in range(INVERSE_ITERATIONS):
        y = solve(y)
    return y


def _batch_last(a):
    m = a.shape[-1]
    return jnp.moveaxis(a.reshape((-1, m, m)), 0, -1)


@jax.custom_jvp
def smallest_eigenvalue(a):
    """a: (..., m, m) symmetric -> (...) its smallest eigenvalue; d lambda = u^T da u."""
    d, e, _ = tridiagonalize(_batch_last(a))
    return smallest_tridiagonal_eigenvalue(d, e).reshape(a.shape[:-2])


@smallest_eigenvalue.defjvp
def _smallest_eigenvalue_jvp(primals, tangents):
    (a,), (da,) = primals, tangents
    d, e, reflectors = tridiagonalize(_batch_last(a))
    value = smallest_tridiagonal_eigenvalue(d, e)
    y = tridiagonal_eigenvector(d, e, value)                     # (m, B), T's eigenvector
    u = jnp.moveaxis(apply_reflectors(reflectors, y), -1, 0).reshape(a.shape[:-1])
    return value.reshape(a.shape[:-2]), jnp.einsum("...i,...ij,...j->...", u, da, u)
