"""The power tasks behind the Task interface: layout, priors, batched cost, gradients, failures.

Why: the RADIUM core only sees `Task`; these pin its contract (dims, priors, cost_batch ==
vmap(cost), finite-difference gradients) on both networks, with fixed keys.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs.power.case_data import load_case
from envs.power.task import make_power_task
from envs.registry import UnknownTaskError, make_task

DIMS = {"power14": (32, 20, 4.0), "power57": (98, 80, 6.0)}
CASE = {"power14": "case14", "power57": "case57"}
N_DIRECTIONS = 4


@pytest.fixture(scope="module", params=["power14", "power57"])
def task(request):
    return make_task(request.param)


def test_layout_and_metadata(task):
    theta_dim, phi_dim, level = DIMS[task.name]
    assert (task.theta_dim, task.phi_dim, task.failure_level) == (theta_dim, phi_dim, level)
    assert [b.name for b in task.theta_blocks] == ["gen_p", "gen_vm", "load_p", "load_q"]
    assert all(b.unit == "p.u." for b in task.theta_blocks)
    assert [b.name for b in task.phi_blocks] == ["line_state"]
    m = task.metadata
    d = load_case(CASE[task.name])
    assert m["base_mva"] == 100.0 and m["penalty"] == 500.0 and m["case"] == CASE[task.name]
    assert m["source"] == "MATPOWER via PYPOWER 5.1.21"
    assert len(m["branch_from_ids"]) == phi_dim and min(m["bus_ids"]) == 1
    assert len(m["load_bus_ids"]) == {"power14": 11, "power57": 42}[task.name]
    assert np.all(d.load_p_min <= d.load_p_max) and np.all(d.load_q_min <= d.load_q_max)
    assert task.description


def test_unknown_case_is_an_error():
    with pytest.raises(ValueError, match="case30"):
        make_power_task("case30")
    with pytest.raises(UnknownTaskError, match="power99"):
        make_task("power99")


def test_priors(task):
    lo, hi = (np.asarray(task.metadata[k], np.float32) for k in ("theta_lower", "theta_upper"))
    theta = np.asarray(task.init_theta(jax.random.key(0), 500))
    assert theta.shape == (500, task.theta_dim) and theta.dtype == np.float32
    assert np.all(theta >= lo) and np.all(theta <= hi)
    phi = np.asarray(task.sample_phi(jax.random.key(1), 2000))
    assert phi.shape == (2000, task.phi_dim)
    assert abs(phi.mean() - 2.3263) < 0.01 and abs(phi.std() - 1.0) < 0.01
    assert abs(np.mean(phi < 0) - 0.01) < 0.002
    inside = task.theta_logprior(jnp.asarray((lo + hi) / 2))
    outside = task.theta_logprior(jnp.asarray(hi + 0.1))
    assert np.isfinite(float(inside)) and float(outside) < float(inside) - 100
    assert float(task.phi_logprior(jnp.full(task.phi_dim, 2.3263))) > float(
        task.phi_logprior(jnp.zeros(task.phi_dim)))


@functools.lru_cache(maxsize=None)
def _kernels(name: str):
    """One compiled batched cost and one value-and-gradient (both arguments) per task."""
    task = make_task(name)
    cost_batch = jax.jit(task.cost_batch)
    grad = jax.jit(jax.value_and_grad(lambda th, ph: jnp.sum(task.cost_batch(th, ph)), argnums=(0, 1)))
    return cost_batch, grad


@pytest.fixture(scope="module")
def kernels(task):
    return _kernels(task.name)


def _fd_check(cost_batch, grad, theta, phi, eps_theta, eps_phi, key):
    """Central differences along the gradient's own direction and N_DIRECTIONS - 1 random unit
    directions, all evaluated in one batch; returns (fd, analytic) pairs and gradient norms."""
    _, (gt, gp) = grad(theta[None], phi[None])
    gt, gp = gt[0], gp[0]

    def directions(g, k):
        d = jax.random.normal(k, (N_DIRECTIONS, g.size)).at[0].set(g)
        return d / jnp.linalg.norm(d, axis=1, keepdims=True)

    kt, kp = jax.random.split(key)
    dt, dp = directions(gt, kt), directions(gp, kp)
    n = N_DIRECTIONS
    ths = jnp.concatenate([theta + eps_theta * dt, theta - eps_theta * dt, jnp.tile(theta, (2 * n, 1))])
    phs = jnp.concatenate([jnp.tile(phi, (2 * n, 1)), phi + eps_phi * dp, phi - eps_phi * dp])
    J = np.asarray(cost_batch(ths, phs), np.float64)
    fd_t = (J[:n] - J[n:2 * n]) / (2 * eps_theta)
    fd_p = (J[2 * n:3 * n] - J[3 * n:]) / (2 * eps_phi)
    return (fd_t, np.asarray(dt @ gt), float(jnp.linalg.norm(gt)),
            fd_p, np.asarray(dp @ gp), float(jnp.linalg.norm(gp)))


def _smooth_point(task):
    """A dispatch away from every kink of the cost (no P at a limit, |V| setpoints inside their
    limits, loads mid-range), with some active violations, and every third line weakened."""
    d = load_case(CASE[task.name])
    gen_p = np.clip(d.gen_pg, d.gen_pmin + 0.05 * (d.gen_pmax - d.gen_pmin), d.gen_pmax)
    theta = np.concatenate([gen_p, np.clip(d.gen_vg, 0.95, 1.05), 0.85 * d.pd[d.load_bus],
                            0.85 * d.qd[d.load_bus]])
    phi = task.sample_phi(jax.random.key(12), 1)[0].at[::3].set(0.3)
    return jnp.asarray(theta, jnp.float32), phi


def test_gradients_match_finite_differences(task, kernels):
    cost_batch, grad = kernels
    theta, phi = _smooth_point(task)
    fd_t, g_t, norm_t, fd_p, g_p, norm_p = _fd_check(cost_batch, grad, theta, phi, 3e-4, 3e-2,
                                                     jax.random.key(13))
    print(f"\n{task.name} FD: d/dtheta {g_t} vs {fd_t} (|g| {norm_t:.1f}); "
          f"d/dphi {g_p} vs {fd_p} (|g| {norm_p:.1f})")
    np.testing.assert_allclose(g_t, fd_t, atol=0.01 * norm_t)
    np.testing.assert_allclose(g_p, fd_p, atol=0.02 * norm_p)
    assert norm_p > 10.0                                                  # phi matters here


def test_cost_batch_equals_vmap_cost(task, kernels):
    cost_batch, grad = kernels
    theta = task.init_theta(jax.random.key(21), 4 * N_DIRECTIONS)
    phi = task.sample_phi(jax.random.key(22), 4 * N_DIRECTIONS)
    fast = np.asarray(cost_batch(theta, phi))
    assert fast.shape == (theta.shape[0],) and np.all(np.isfinite(fast))
    if task.name == "power14":                                   # one extra compile is enough
        ref = np.asarray(jax.jit(jax.vmap(task.cost))(theta, phi))
        np.testing.assert_allclose(fast, ref, rtol=1e-5)
    single, _ = grad(theta[:1], phi[:1])                         # cost_batch at B = 1
    np.testing.assert_allclose(fast[0], float(single), rtol=1e-5)


def test_jit_equals_eager():
    """Eager (op by op, with the flow itself compiled on its own) equals the fully jitted cost."""
    task = make_task("power14")
    theta = task.init_theta(jax.random.key(31), 1)[0]
    phi = task.sample_phi(jax.random.key(32), 1)[0]
    eager = float(task.cost(theta, phi))
    jitted, _ = _kernels("power14")[1](theta[None], phi[None])
    np.testing.assert_allclose(eager, float(jitted), rtol=1e-5)
    sim = task.simulate(theta, phi)
    np.testing.assert_allclose(float(sim["cost"]), eager, rtol=1e-5)
    assert set(sim) >= {"vm", "va", "gen_p", "gen_q", "load_p", "load_q", "line_strength",
                        "converged", "max_mismatch", "cost", "generation_cost", "violation"}


def test_case_dispatch_costs(task, kernels):
    """The MATPOWER case's own setpoints on the intact network: finite; both exceed J* (case14's
    generator |V| setpoints are above VMAX = 1.06, case57's lowest |V| is under VMIN = 0.94)."""
    cost_batch, _ = kernels
    d = load_case(CASE[task.name])
    theta = np.concatenate([d.gen_pg, d.gen_vg, d.pd[d.load_bus], d.qd[d.load_bus]]).astype(np.float32)
    phi = np.full(task.phi_dim, 20.0, np.float32)
    sim = task.simulate(jnp.asarray(theta), jnp.asarray(phi))
    print(f"\n{task.name}: case dispatch J = {float(sim['cost']):.3f} (generation "
          f"{float(sim['generation_cost']):.3f}, violation {float(sim['violation']):.4f} p.u.)")
    assert bool(sim["converged"]) and np.isfinite(float(sim["cost"]))
    assert float(sim["cost"]) > task.failure_level > float(sim["generation_cost"])
    phi16 = task.sample_phi(jax.random.key(5), 4 * N_DIRECTIONS)
    J = np.asarray(cost_batch(jnp.tile(jnp.asarray(theta), (4 * N_DIRECTIONS, 1)), phi16))
    assert np.all(np.isfinite(J)) and np.all(J < task.metadata["nonconverged_cost"])
