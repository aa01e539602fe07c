"""The search tasks behind the Task interface: layout, priors, Bézier paths, detection cost.

Why: pins search3v5 / search6v10 / search12v20 to the paper's dims and the research code's game
(5 control points, 100 steps, r = 0.5 m, soft-min / soft-max cost, J* = 0) with known answers.
"""

from __future__ import annotations


import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs.bezier import bernstein_basis, bezier
from envs.registry import make_task
from task_kernels import (check_finite_and_directional_derivative, check_jit_and_batch,
                          task_kernels as _kernels)
from envs.search.task import make_search_task

DIMS = {"search3v5": (3, 5, 30, 50, 3.2, 2.0), "search6v10": (6, 10, 60, 100, 4.0, 6.4),
        "search12v20": (12, 20, 120, 200, 4.0, 12.8)}


@pytest.fixture(scope="module", params=sorted(DIMS))
def task(request):
    return make_task(request.param)




def _still(points: int, xy) -> np.ndarray:
    """Control points of an agent parked at xy: (points * 2,)."""
    return np.tile(np.asarray(xy, np.float32), points)


def test_layout(task):
    ns, nh, dt, dp, w, h = DIMS[task.name]
    assert (task.theta_dim, task.phi_dim, task.failure_level) == (dt, dp, 0.0)
    assert [b.name for b in task.theta_blocks] == [f"seeker_{i}" for i in range(ns)]
    assert [b.name for b in task.phi_blocks] == [f"hider_{i}" for i in range(nh)]
    assert all(b.size == 10 and b.unit == "m" for b in task.theta_blocks + task.phi_blocks)
    m = task.metadata
    assert (m["arena_width_m"], m["arena_height_m"], m["control_points"]) == (w, h, 5)
    assert (m["steps"], m["sensing_radius_m"]) == (100, 0.5)
    assert m["max_speed_mps"] == pytest.approx((w + h) / 10.0)
    with pytest.raises(ValueError, match="search2v2"):
        make_search_task("search2v2")


def test_priors(task):
    lo, hi = (np.asarray(task.metadata[k]) for k in ("arena_lower_m", "arena_upper_m"))
    theta = np.asarray(task.init_theta(jax.random.key(0), 64))
    phi = np.asarray(task.sample_phi(jax.random.key(1), 64))
    assert theta.shape == (64, task.theta_dim) and theta.dtype == np.float32
    assert phi.shape == (64, task.phi_dim)
    for x, starts in ((theta, "seeker_starts_m"), (phi, "hider_starts_m")):
        pts = x.reshape(64, -1, 5, 2)
        assert np.all(pts >= lo) and np.all(pts <= hi)
        first = np.broadcast_to(task.metadata[starts], pts[:, :, 0].shape)
        np.testing.assert_allclose(pts[:, :, 0], first)
    lp = np.asarray(jax.vmap(task.theta_logprior)(jnp.asarray(theta)))
    assert np.all(np.isfinite(lp))
    assert np.all(np.isfinite(jax.vmap(task.phi_logprior)(jnp.asarray(phi))))
    centre = jnp.zeros(task.phi_dim)
    outside = centre.at[0].set(float(hi[0]) + 1.0)      # one control point 1 m outside
    assert float(task.phi_logprior(outside)) < float(task.phi_logprior(centre)) - 15.0
    assert float(task.theta_logprior(jnp.full(task.theta_dim, -10.0))) < -1000.0


def test_bezier_endpoints_and_basis():
    control = jax.random.normal(jax.random.key(2), (3, 5, 2))
    curve = bezier(control, jnp.linspace(0.0, 1.0, 11))
    assert curve.shape == (3, 11, 2)
    np.testing.assert_allclose(curve[:, 0], control[:, 0], atol=1e-6)
    np.testing.assert_allclose(curve[:, -1], control[:, -1], atol=1e-6)
    np.testing.assert_allclose(bernstein_basis(5, jnp.linspace(0, 1, 7)).sum(1), 1.0, atol=1e-6)
    line = jnp.stack([jnp.linspace(0, 1, 5), jnp.zeros(5)], -1)   # evenly spaced: x(t) = t
    np.testing.assert_allclose(bezier(line, jnp.array([0.3]))[0], [0.3, 0.0], atol=1e-6)


def test_cost_and_gradient():
    """Finite everywhere on prior draws; the gradient matches a central difference (float32)."""
    task = make_task("search3v5")
    theta = task.init_theta(jax.random.key(3), 4)
    phi = task.sample_phi(jax.random.key(4), 4)
    cases = [(theta[k], phi[k]) for k in range(4)]
    cases.append((theta[0] * 0.0, phi[0] * 0.0))        # everyone on one spot: distance 0
    cases.append((theta[0] * 10.0, phi[0] - 50.0))       # far outside the arena
    check_finite_and_directional_derivative(task, cases, theta[0], phi[0], key=5, eps=2e-3,
                                            abs_tol=2e-3)


def test_jit_matches_eager_and_batch_matches_single():
    check_jit_and_batch(make_task("search3v5"), n=6, key=7, rtol=1e-5, atol=1e-6)


def test_known_answers():
    """A seeker parked on a hider's path detects it; a hider far from every seeker escapes."""
    task = make_task("search3v5")
    _, _, _, simulate = _kernels(task.name)
    corner = (-1.5, -0.9)
    seekers = np.concatenate([_still(5, corner)] * 3)
    hiders = np.concatenate([_still(5, (1.5, 0.9))] + [_still(5, (-1.4, -0.8))] * 4)
    out = simulate(jnp.asarray(seekers), jnp.asarray(hiders))
    margin = np.asarray(out["hider_margin"])
    assert margin[0] > 2.0 and np.all(margin[1:] < -0.3)        # hider 0 about 3.4 m away
    assert float(out["cost"]) > task.failure_level and int(out["escaped"]) == 1
    assert bool(out["hider_detected"][1]) and not bool(out["hider_detected"][0])
    # hider 0 runs along y = 0 from x = +1.4 to -1.4; seeker 0 waits at the origin
    run = np.stack([np.linspace(1.4, -1.4, 5), np.zeros(5)], -1).reshape(-1).astype(np.float32)
    seekers[:10] = _still(5, (0.0, 0.0))
    out = simulate(jnp.asarray(seekers), jnp.asarray(np.concatenate([run, hiders[10:]])))
    assert float(out["hider_margin"][0]) < -0.4 and int(out["hider_closest_seeker"][0]) == 0
    assert float(out["hider_min_distance"][0]) < 0.05 and float(out["cost"]) < task.failure_level


def test_simulate_outputs(task):
    _, _, _, simulate = _kernels(task.name)
    ns, nh = DIMS[task.name][:2]
    theta, phi = task.init_theta(jax.random.key(9), 1)[0], task.sample_phi(jax.random.key(10), 1)[0]
    out = simulate(theta, phi)
    assert out["time"].shape == (101,) and float(out["time"][-1]) == pytest.approx(10.0)
    assert out["seeker_positions"].shape == (101, ns, 2)
    assert out["hider_positions"].shape == (101, nh, 2)
    assert out["seeker_targets"].shape == (101, ns, 2) and out["hider_margin"].shape == (nh,)
    assert float(out["cost"]) == pytest.approx(float(_kernels(task.name)[0](theta, phi)), abs=1e-5)
    step = np.linalg.norm(np.diff(np.asarray(out["hider_positions"]), axis=0), axis=-1)
    assert step.max() <= task.metadata["max_speed_mps"] * 0.1 + 1e-5   # speed cap
    assert np.all(np.asarray(out["hider_min_distance"]) >= 0.0)
