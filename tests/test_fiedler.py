"""`fiedler_value` (lambda_2 of a weighted Laplacian) without LAPACK: accuracy, gradient, HLO.

Why: eigvalsh lowers to a LAPACK FFI custom call that blocks inside XLA's intra-op pool; two
such jitted computations at once (evaluation thread + sampler) hung the process at 0 % CPU
(reproduced with batches of 15000 matrices x 40 calls in two threads). No custom call, no hang;
tests/test_lapack_guard.py covers the coordinator's guard for tasks that do call LAPACK.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs.formation.connectivity import fiedler_value
from envs.formation.tridiagonal import smallest_eigenvalue


def random_weights(rng, n, count, density=1.0):
    w = np.triu(rng.uniform(0.0, 1.0, (count, n, n)) * (rng.uniform(size=(count, n, n)) < density), 1)
    return w + np.swapaxes(w, -1, -2)


def reference(w):
    w = np.asarray(w, np.float64)
    lap = np.eye(w.shape[-1]) * w.sum(-1)[..., None] - w
    return np.linalg.eigvalsh(lap)[..., 1]


@pytest.mark.parametrize("n", [2, 3, 5, 10, 12])
def test_matches_float64_eigvalsh(n):
    rng = np.random.default_rng(n)
    w = np.concatenate([random_weights(rng, n, 200), random_weights(rng, n, 200, 0.3)])
    w = w.astype(np.float32)
    got = np.asarray(jax.jit(fiedler_value)(jnp.asarray(w)))
    scale = np.abs(np.linalg.eigvalsh(np.eye(n) * w.sum(-1)[..., None] - w)).max()
    assert np.abs(got - reference(w)).max() <= 1e-6 * max(scale, 1.0)


@pytest.mark.parametrize("n", [5, 10])
def test_disconnected_and_repeated_eigenvalues(n):
    complete = np.full((n, n), 0.7, np.float32) - 0.7 * np.eye(n, dtype=np.float32)  # n * 0.7 x (n-1)
    split = np.zeros((n, n), np.float32)
    split[:2, :2], split[2:, 2:] = complete[:2, :2], complete[2:, 2:]                # two parts
    isolated = complete.copy()
    isolated[0, :] = isolated[:, 0] = 0.0                                            # one drone cut
    w = np.stack([complete, split, isolated, np.zeros((n, n), np.float32)])
    got = np.asarray(jax.jit(fiedler_value)(jnp.asarray(w)))
    np.testing.assert_allclose(got, [0.7 * n, 0.0, 0.0, 0.0], atol=1e-5)
    grad = jax.jit(jax.grad(lambda x: fiedler_value(x).sum()))(jnp.asarray(w))
    assert np.isfinite(np.asarray(grad)).all()


def test_jit_equals_eager_and_batch_shapes():
    rng = np.random.default_rng(1)
    w = jnp.asarray(random_weights(rng, 5, 24).reshape(4, 6, 5, 5), jnp.float32)
    eager = np.asarray(fiedler_value(w))
    assert eager.shape == (4, 6)
    np.testing.assert_allclose(np.asarray(jax.jit(fiedler_value)(w)), eager, rtol=1e-6, atol=1e-6)
    assert fiedler_value(w[0, 0]).shape == ()


@pytest.mark.parametrize("n", [5, 10])
def test_gradient_is_v2_outer_product(n):
    """d lambda_2 / d A_ij against the analytic eigh gradient (float64 numpy) and float64 finite
    differences along a symmetric direction, on a non-degenerate graph."""
    rng = np.random.default_rng(10 + n)
    w = random_weights(rng, n, 3)
    lap = np.eye(n) * w.sum(-1)[..., None] - w
    vals, vecs = np.linalg.eigh(lap)
    assert (vals[:, 2] - vals[:, 1] > 1e-2).all()
    v2 = vecs[..., 1]
    # lambda_2 = v^T (D - A) v, D_ii = sum_j A_ij: d lambda / d A_ij = v_i^2 - v_i v_j
    expected = v2[:, :, None] ** 2 - v2[:, :, None] * v2[:, None, :]
    got = np.asarray(jax.jit(jax.grad(lambda x: fiedler_value(x).sum()))(jnp.asarray(w, jnp.float32)))
    np.testing.assert_allclose(got, expected, atol=2e-5)
    with jax.enable_x64(True):
        direction = random_weights(rng, n, 3)
        f = jax.jit(fiedler_value)
        _, tangent = jax.jvp(f, (jnp.asarray(w),), (jnp.asarray(direction),))
        h = 1e-6
        fd = (np.asarray(f(jnp.asarray(w + h * direction)))
              - np.asarray(f(jnp.asarray(w - h * direction)))) / (2 * h)
        np.testing.assert_allclose(np.asarray(tangent), fd, rtol=1e-6, atol=1e-8)
        np.testing.assert_allclose(np.asarray(f(jnp.asarray(w))), vals[:, 1], atol=1e-12)


@pytest.mark.parametrize("n", [2, 5, 10])
def test_lowered_program_has_no_custom_call(n):
    w = jnp.ones((7, n, n))
    for fn in (fiedler_value, jax.grad(lambda x: fiedler_value(x).sum())):
        assert "custom_call" not in jax.jit(fn).lower(w).as_text()
        assert "custom-call" not in jax.jit(fn).lower(w).compile().as_text()


@pytest.mark.parametrize("m", [1, 2, 4, 9])
def test_smallest_eigenvalue_of_general_symmetric_matrices(m):
    """Indefinite matrices (not Laplacians): the value against float64 eigh, and the gradient
    (u u^T for the unit eigenvector u) where the smallest eigenvalue is well separated."""
    rng = np.random.default_rng(m)
    a = rng.normal(size=(300, m, m))
    a = (a + np.swapaxes(a, -1, -2)).astype(np.float32)
    vals, vecs = np.linalg.eigh(a.astype(np.float64))
    got = np.asarray(jax.jit(smallest_eigenvalue)(jnp.asarray(a)))
    assert np.abs(got - vals[:, 0]).max() <= 2e-6 * np.abs(vals).max()
    grad = np.asarray(jax.jit(jax.grad(lambda x: smallest_eigenvalue(x).sum()))(jnp.asarray(a)))
    separated = (vals[:, 1] - vals[:, 0] > 0.1) if m > 1 else np.ones(300, bool)
    u = vecs[..., 0]
    np.testing.assert_allclose(grad[separated], (u[:, :, None] * u[:, None, :])[separated], atol=5e-5)
