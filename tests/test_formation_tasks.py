"""The formation tasks behind the Task interface: layout, priors, wind field, Fiedler value, cost.

Why: pins formation5 / formation10 to the research code's drones (3 control points, PD-tracked
double integrators, 600 steps, R = 0.5 m, J* = 10) and our 1280-number wind field, known answers.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs.formation.connectivity import fiedler_value, symmetric_from_pairs
from envs.formation.task import make_formation_task
from envs.formation.wind import grid_shape, make_wind_grid, wind_force, wind_lookup, wind_table
from envs.registry import make_task
from task_kernels import (check_finite_and_directional_derivative, check_jit_and_batch,
                          task_kernels as _kernels)

DIMS = {"formation5": (5, 30, 1290), "formation10": (10, 60, 1325)}


@pytest.fixture(scope="module", params=sorted(DIMS))
def task(request):
    return make_task(request.param)




def test_layout(task):
    n, theta_dim, phi_dim = DIMS[task.name]
    assert (task.theta_dim, task.phi_dim, task.failure_level) == (theta_dim, phi_dim, 10.0)
    assert [b.name for b in task.theta_blocks] == [f"drone_{k}" for k in range(n)]
    assert all(b.size == 6 and b.unit == "m" for b in task.theta_blocks)
    assert [(b.name, b.size) for b in task.phi_blocks] == [
        ("wind_x", 640), ("wind_y", 640), ("link_strength", n * (n - 1) // 2)]
    m = task.metadata
    assert (m["steps"], m["comm_range_m"]) == (600, 0.5)
    assert (m["wind_grid"], m["wind_dim"]) == ([32, 20], 1280)
    assert make_formation_task(n, n_points=5).theta_dim == n * 10   # the paper's 100 for n = 10
    assert m["goal_m"] == pytest.approx([1.1, 0.0])


def test_wind_dimension_is_configurable():
    t = make_formation_task(5, wind_dim=96)
    assert t.phi_dim == 96 + 10 and t.metadata["wind_grid"] == list(grid_shape(96, 3.2, 3.0))
    assert grid_shape(1280, 3.2, 3.0) == (32, 20)
    for bad in (7, 10, 2 * 13):   # odd; 5 = prime cells; 13 cells
        with pytest.raises(ValueError, match="wind_dim"):
            grid_shape(bad, 3.2, 3.0)


def test_priors(task):
    n = DIMS[task.name][0]
    theta = np.asarray(task.init_theta(jax.random.key(0), 32))
    phi = np.asarray(task.sample_phi(jax.random.key(1), 400))
    assert theta.shape == (32, task.theta_dim) and phi.shape == (400, task.phi_dim)
    assert theta.dtype == phi.dtype == np.float32
    wind, links = phi[:, :1280], phi[:, 1280:]
    assert abs(wind.mean()) < 0.01 and abs(wind.std() - 1.0) < 0.01
    assert abs(links.mean() - 2.0537) < 0.1 and abs(links.std() - 1.0) < 0.1
    pts = theta.reshape(32, n, 3, 2)   # straight lines from the start toward the goal
    line = np.broadcast_to([-1.1, 0.0, 1.1], (n, 3))
    np.testing.assert_allclose(pts[:, :, :, 0].mean(0), line, atol=0.1)
    lp_theta = jax.vmap(task.theta_logprior)(jnp.asarray(theta))
    lp_phi = jax.vmap(task.phi_logprior)(jnp.asarray(phi))
    assert np.all(np.isfinite(lp_theta)) and np.all(np.isfinite(lp_phi))
    assert float(task.theta_logprior(jnp.full(task.theta_dim, 3.0))) < float(lp_theta.min()) - 500
    assert float(task.phi_logprior(jnp.asarray(phi[0]) + 10.0)) < float(lp_phi.min()) - 1000


def test_fiedler_value():
    lam2, grad = jax.jit(fiedler_value), jax.jit(jax.grad(fiedler_value))
    for n in (2, 5, 10):   # complete graph K_n with unit weights: lambda_2 = n
        assert float(lam2(jnp.ones((n, n)) - jnp.eye(n))) == pytest.approx(n, rel=1e-5)
        path = jnp.eye(n, k=1) + jnp.eye(n, k=-1)
        expected = 2 * (1 - math.cos(math.pi / n))
        assert float(lam2(path)) == pytest.approx(expected, abs=1e-5)
    split = jnp.zeros((6, 6)).at[:3, :3].set(1.0).at[3:, 3:].set(1.0)   # two components
    assert abs(float(lam2(split))) < 1e-5
    for w in (jnp.ones((5, 5)), jnp.zeros((5, 5))):   # repeated eigenvalues
        assert np.all(np.isfinite(grad(w)))
    assert np.all(np.isfinite(grad(split)))
    sym = symmetric_from_pairs(jnp.arange(1.0, 4.0), 3)
    np.testing.assert_array_equal(sym, [[0, 1, 2], [1, 0, 3], [2, 3, 0]])


def test_wind_field():
    """The lattice look-up matches the exact field; prior std = max thrust inside the arena."""
    grid = make_wind_grid(1280, np.array([-1.6, -1.5]), np.array([1.6, 1.5]), 1.0, 0.5)
    weights = jax.random.normal(jax.random.key(2), (64, 2, 32, 20))
    points = jax.random.uniform(jax.random.key(3), (40, 2), minval=-2.0, maxval=2.0)
    exact = jax.vmap(lambda w: wind_force(grid, w, points))(weights)
    looked = jax.vmap(lambda w: wind_lookup(grid, wind_table(grid, w), points))(weights)
    assert float(jnp.max(jnp.abs(exact - looked))) < 0.02
    centre = jax.vmap(lambda w: wind_force(grid, w, jnp.array([[0.3, -0.2]])))(
        jax.random.normal(jax.random.key(4), (2000, 2, 32, 20)))
    assert float(jnp.std(centre)) == pytest.approx(1.0, rel=0.08)


def test_zero_wind_is_the_plain_double_integrator():
    """phi with zero wind: the drones follow an independent numpy Euler loop of the PD law."""
    task = make_task("formation5")
    theta = task.init_theta(jax.random.key(5), 1)[0]
    phi = task.sample_phi(jax.random.key(6), 1)[0].at[:1280].set(0.0)
    out = _kernels(task.name)[3](theta, phi)
    assert float(jnp.max(jnp.abs(out["wind_force"]))) == 0.0
    control = np.asarray(theta, np.float64).reshape(5, 3, 2)
    t = np.arange(601) / 600.0
    basis = np.stack([(1 - t) ** 2, 2 * (1 - t) * t, t ** 2], -1)
    targets = np.einsum("kp,npd->knd", basis, control)
    p = np.array(task.metadata["starts_m"], np.float64)
    v = np.zeros_like(p)
    for k in range(600):
        p, v = p + 0.05 * v, v + 0.05 * (-10.0 * (p - targets[k]) - 5.0 * v) / 0.2
    np.testing.assert_allclose(np.asarray(out["positions"][-1]), p, atol=1e-4)
    np.testing.assert_allclose(np.asarray(out["velocities"][-1]), v, atol=1e-4)


def test_cost_and_gradient():
    """Finite on prior draws; the gradient matches a central difference (float32, loose)."""
    task = make_task("formation5")
    theta = task.init_theta(jax.random.key(7), 2)
    phi = task.sample_phi(jax.random.key(8), 2)
    extreme = (theta[0] * 5.0, phi[0] * 30.0)   # drones thrown far outside the arena
    check_finite_and_directional_derivative(
        task, [(theta[0], phi[0]), (theta[1], phi[1]), extreme], theta[1], phi[1], key=9,
        eps=1e-3, abs_tol=0.05)


def test_jit_matches_eager_and_batch_matches_single():
    check_jit_and_batch(make_task("formation5"), n=3, key=11, rtol=1e-4)


def test_simulate_outputs(task):
    n = DIMS[task.name][0]
    theta = task.init_theta(jax.random.key(13), 1)[0]
    phi = task.sample_phi(jax.random.key(14), 1)[0]
    out = _kernels(task.name)[3](theta, phi)
    for key in ("positions", "velocities", "targets", "wind_force"):
        assert out[key].shape == (601, n, 2)
    assert out["time"].shape == out["lambda2"].shape == out["min_separation"].shape == (601,)
    np.testing.assert_allclose(out["positions"][0], task.metadata["starts_m"])
    assert np.all(np.asarray(out["lambda2"]) > -1e-4)
    terms = sum(float(out[k]) for k in ("connectivity_cost", "goal_cost", "collision_cost"))
    assert float(out["cost"]) == pytest.approx(terms, rel=1e-6)
    assert np.isfinite(float(out["cost"])) and float(out["goal_cost"]) >= 1.0   # 10 sqrt(0.01)
