"""Jitted kernels of a registered task, compiled once per test session and shared by test files."""

from __future__ import annotations

import functools

import jax

from envs.registry import make_task


@functools.lru_cache(maxsize=None)
def task_kernels(name: str):
    """(cost, cost_batch, value_and_grad of cost in both arguments, simulate), each jitted."""
    t = make_task(name)
    return (jax.jit(t.cost), jax.jit(t.cost_batch),
            jax.jit(jax.value_and_grad(t.cost, argnums=(0, 1))), jax.jit(t.simulate))


def check_finite_and_directional_derivative(task, cases, theta, phi, key: int, eps: float,
                                            abs_tol: float, rel_tol: float = 0.05) -> None:
    """Cost and both gradients finite on every (theta, phi) of `cases`; at (theta, phi) the
    gradient's directional derivative along a random unit direction (fixed `key`) matches a
    central finite difference of step `eps` (float32, so loose tolerances)."""
    import jax.numpy as jnp
    import numpy as np
    import pytest

    cost, _, grad, _ = task_kernels(task.name)
    for th, ph in cases:
        value, (g_theta, g_phi) = grad(th, ph)
        assert np.isfinite(float(value))
        assert np.all(np.isfinite(g_theta)) and np.all(np.isfinite(g_phi))
    d_theta = jax.random.normal(jax.random.key(key), (task.theta_dim,))
    d_phi = jax.random.normal(jax.random.key(key + 1), (task.phi_dim,))
    d_theta, d_phi = d_theta / jnp.linalg.norm(d_theta), d_phi / jnp.linalg.norm(d_phi)
    fd = (cost(theta + eps * d_theta, phi + eps * d_phi)
          - cost(theta - eps * d_theta, phi - eps * d_phi)) / (2 * eps)
    _, (g_theta, g_phi) = grad(theta, phi)
    analytic = float(g_theta @ d_theta + g_phi @ d_phi)
    assert float(fd) == pytest.approx(analytic, rel=rel_tol, abs=abs_tol)


def check_jit_and_batch(task, n: int, key: int, rtol: float, atol: float = 0.0) -> None:
    """jit(cost) equals the eager cost, and cost_batch equals the per-pair costs, on n prior draws."""
    import numpy as np
    import pytest

    cost, cost_batch, _, _ = task_kernels(task.name)
    theta = task.init_theta(jax.random.key(key), n)
    phi = task.sample_phi(jax.random.key(key + 1), n)
    eager = float(task.cost(theta[0], phi[0]))
    assert float(cost(theta[0], phi[0])) == pytest.approx(eager, rel=rtol, abs=atol)
    singles = np.array([float(cost(theta[k], phi[k])) for k in range(n)])
    np.testing.assert_allclose(np.asarray(cost_batch(theta, phi)), singles, rtol=rtol, atol=atol)
