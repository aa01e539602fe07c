"""A static sparse LU (no pivoting) planned once in numpy and run in JAX on (entries, batch) arrays.

Why: the power-flow Jacobian has a fixed sparsity pattern, so ordering, symbolic fill and a
level schedule are computed once; every batched gather/scatter then vectorises over the batch,
which is what makes batched Newton flows fast on CPU (a vmapped dense solve does not amortise).

Layout: a matrix is a (nnz, B) array of its entries in the filled pattern (fill entries zero);
vectors are (n, B) in the permuted order `perm` (row/column p of the factored matrix is the
original row/column perm[p]); the caller permutes in and out.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax.numpy as jnp
import numpy as np


@dataclass(frozen=True)
class Level:
    """Updates of one elimination level (int32 entry ids; mT = updates in this level):
    a(i, j) -= a(i, k) a(k, j) / a(k, k) for every pivot k of the level (L kept unscaled)."""

    piv: np.ndarray      # (k,) pivot columns eliminated in this level
    t_dst: np.ndarray    # (mT,) entry (i, j)
    t_l: np.ndarray      # (mT,) entry (i, k)
    t_u: np.ndarray      # (mT,) entry (k, j)
    t_piv: np.ndarray    # (mT,) entry (k, k)


@dataclass(frozen=True)
class SolveLevel:
    """One level of a triangular sweep: x[dst] -= a[e] * x[src] (* dinv[src] for U sweeps)."""

    e: np.ndarray
    dst: np.ndarray
    src: np.ndarray


@dataclass(frozen=True)
class LUPlan:
    """Ordering, filled pattern and level schedules of one structurally symmetric matrix."""

    n: int
    perm: np.ndarray                   # (n,) permuted position -> original index
    rows: np.ndarray                   # (nnz,) permuted row of each entry
    cols: np.ndarray                   # (nnz,) permuted column
    entry: np.ndarray                  # (n, n) entry id or -1, permuted coordinates
    diag: np.ndarray                   # (n,) entry id of each diagonal
    scale: np.ndarray                  # (nnz,) entry whose value divides each entry at the end
    factor_levels: tuple[Level, ...]
    lower: tuple[SolveLevel, ...]      # L y = b          (unit lower)
    upper: tuple[SolveLevel, ...]      # U x = y
    upper_t: tuple[SolveLevel, ...]    # U^T w = g        (lower, diagonal U)
    lower_t: tuple[SolveLevel, ...]    # L^T z = w        (unit upper)
    flops: int                         # multiply-adds of one factorization

    @property
    def nnz(self) -> int:
        return len(self.rows)

    @property
    def n_levels(self) -> int:
        return len(self.factor_levels)


def minimum_degree(pattern: np.ndarray) -> np.ndarray:
    """Greedy minimum-degree ordering of a symmetric boolean (n, n) pattern (ties: lowest index)."""
    n = pattern.shape[0]
    adj = [set(np.flatnonzero(pattern[i])) - {i} for i in range(n)]
    alive, order = set(range(n)), []
    while alive:
        v = min(alive, key=lambda u: (len(adj[u]), u))
        nbrs = adj[v]
        for u in nbrs:
            adj[u] |= nbrs - {u}
            adj[u].discard(v)
        alive.remove(v)
        order.append(v)
    return np.asarray(order)


def _i32(x) -> np.ndarray:
    return np.asarray(x, dtype=np.int32).reshape(-1)


def plan_lu(pattern: np.ndarray, perm: np.ndarray | None = None) -> LUPlan:
    """Plan the LU of a matrix with the (n, n) boolean `pattern` (made structurally symmetric)."""
    pattern = np.asarray(pattern, bool)
    pattern = pattern | pattern.T | np.eye(len(pattern), dtype=bool)
    n = len(pattern)
    perm = minimum_degree(pattern) if perm is None else np.asarray(perm)
    filled = pattern[np.ix_(perm, perm)].copy()
    for k in range(n):                                   # symbolic elimination, no pivoting
        below = np.flatnonzero(filled[k + 1:, k]) + k + 1
        right = np.flatnonzero(filled[k, k + 1:]) + k + 1
        filled[np.ix_(below, right)] = True
    rows, cols = np.nonzero(filled)
    entry = -np.ones((n, n), dtype=np.int64)
    entry[rows, cols] = np.arange(len(rows))

    # Level of a column: 1 + the deepest earlier column that updates it (L(k, j) != 0, j < k).
    level = np.zeros(n, dtype=int)
    for k in range(n):
        prev = np.flatnonzero(filled[k, :k])
        level[k] = 1 + (level[prev].max() if prev.size else -1)
    blevel = np.zeros(n, dtype=int)                      # the same, from the bottom, for U x = y
    for k in range(n - 1, -1, -1):
        nxt = np.flatnonzero(filled[k, k + 1:]) + k + 1
        blevel[k] = 1 + (blevel[nxt].max() if nxt.size else -1)

    factor_levels, lower, upper_t, flops = [], [], [], 0
    for lev in range(level.max() + 1):
        piv = np.flatnonzero(level == lev)
        t_dst, t_l, t_u, t_piv, l_sweep, ut_sweep = [], [], [], [], [], []
        for k in piv:
            below = np.flatnonzero(filled[k + 1:, k]) + k + 1
            right = np.flatnonzero(filled[k, k + 1:]) + k + 1
            for i in below:
                t_dst += list(entry[i, right]); t_l += [entry[i, k]] * len(right)
                t_u += list(entry[k, right]); t_piv += [entry[k, k]] * len(right)
            l_sweep += [(entry[i, k], i, k) for i in below]        # L y = b: y[i] -= L(i,k) y[k]
            ut_sweep += [(entry[k, i], i, k) for i in right]       # U^T w = g: g[i] -= U(k,i) w[k]
        flops += len(t_dst)
        factor_levels.append(Level(_i32(piv), _i32(t_dst), _i32(t_l), _i32(t_u), _i32(t_piv)))
        lower.append(_solve_level(l_sweep))
        upper_t.append(_solve_level(ut_sweep))

    upper, lower_t = [], []
    for lev in range(blevel.max() + 1):
        piv = np.flatnonzero(blevel == lev)
        # U x = y: y[i] -= U(i, k) x[k] for i < k;  L^T z = w: w[i] -= L(k, i) z[k] for i < k.
        upper.append(_solve_level(
            [(entry[i, k], i, k) for k in piv for i in np.flatnonzero(filled[:k, k])]))
        lower_t.append(_solve_level(
            [(entry[k, i], i, k) for k in piv for i in np.flatnonzero(filled[k, :k])]))

    diag = entry[np.arange(n), np.arange(n)]
    scale = np.where(rows > cols, diag[cols], len(rows))      # L(i,k) /= U(k,k); U / "1"
    return LUPlan(n, np.asarray(perm), _i32(rows), _i32(cols), entry, _i32(diag), _i32(scale),
                  tuple(factor_levels), tuple(lower), tuple(upper), tuple(upper_t),
                  tuple(lower_t), flops)


def _solve_level(triples) -> SolveLevel:
    e, dst, src = zip(*triples) if triples else ([], [], [])
    return SolveLevel(_i32(e), _i32(dst), _i32(src))


def factor(plan: LUPlan, a):
    """LU of the (nnz, B) entries `a`, no pivoting: returns L (unit, strict lower) and U (upper,
    with diagonal) in the same (nnz, B) layout. One scatter-add per level; L is scaled once."""
    for lev in plan.factor_levels:
        if lev.t_dst.size:
            a = a.at[lev.t_dst].add(-a[lev.t_l] * a[lev.t_u] / a[lev.t_piv])
    one = jnp.ones((1,) + a.shape[1:], a.dtype)
    return a / jnp.concatenate([a, one])[plan.scale]


def _sweep(levels, lu, x, dinv=None):
    for lev in levels:
        if lev.e.size:
            xs = x[lev.src] if dinv is None else x[lev.src] * dinv[lev.src]
            x = x.at[lev.dst].add(-lu[lev.e] * xs)
    return x if dinv is None else x * dinv


def solve(plan: LUPlan, lu, b):
    """x with A x = b for the factored (nnz, B) `lu` and (n, B) `b`, both in permuted order."""
    dinv = 1.0 / lu[plan.diag]
    return _sweep(plan.upper, lu, _sweep(plan.lower, lu, b), dinv)


def solve_transpose(plan: LUPlan, lu, g):
    """z with A^T z = g (the adjoint solve of the implicit-function gradient)."""
    dinv = 1.0 / lu[plan.diag]
    return _sweep(plan.lower_t, lu, _sweep(plan.upper_t, lu, g, dinv))


def matvec(plan: LUPlan, a, v):
    """A v for unfactored (nnz, B) entries `a` and (n, B) `v` (fill entries are zero)."""
    return jnp.zeros_like(v).at[plan.rows].add(a * v[plan.cols])
