"""drone_static / drone_dynamic: dims, priors, dynamics, cost physics, gradients, jit, theta0 files.

Small render budgets and short horizons (the policy's 32x32 input is kept); the gradient test
runs the closed loop with a policy that does not look (see its docstring).
"""

from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs.weights as weights
from envs.drone.task import (DroneConfig, Carry, TREE_HI, TREE_LO, advance, drone_network,
                             landing_cost, make_drone_task, rollout, split_phi)
from envs.render import RenderConfig

TINY = RenderConfig(width=32, height=32, march_steps=6, shadow_steps=0, max_dist=50.0,
                    scene_top=2.05, hard_min_march=True)


@pytest.fixture(scope="module")
def net():
    return drone_network()


@pytest.fixture(scope="module")
def theta_rand(net):
    return np.asarray(net.init(jax.random.PRNGKey(0)))


def straight_theta(net, speed=1.5):
    """All weights zero, output bias so that the policy flies straight at `speed` m/s."""
    params = {n: jnp.zeros(s) for n, s in net.layout.entries}
    params["dense4/b"] = jnp.asarray([np.arctanh(speed / 2.0), 0.0])
    return np.asarray(net.layout.flatten(params))


def test_dims_blocks_and_metadata(theta_rand):
    for name, n_trees, n_moving in (("drone_static", 5, 0), ("drone_dynamic", 3, 2)):
        task = make_drone_task(name, theta0=theta_rand)
        assert task.theta_dim == 83_619 and task.phi_dim == 12 and task.failure_level == 6.5
        assert task.metadata["n_trees"] == n_trees and task.metadata["n_moving_trees"] == n_moving
        assert sum(b.size for b in task.phi_blocks) == 12
        assert len(task.theta_blocks) == 16 and task.theta_blocks[-1].stop == 83_619
        json.dumps(task.metadata)
        th = task.init_theta(jax.random.PRNGKey(1), 3)
        assert th.shape == (3, 83_619) and np.array_equal(th[2], theta_rand)
        assert float(task.theta_logprior(th[0])) > float(task.theta_logprior(th[0] + 0.5))
    with pytest.raises(ValueError):
        make_drone_task("drone_fast", theta0=theta_rand)


def test_prior_samples_finite_and_in_support(theta_rand):
    task = make_drone_task("drone_dynamic", theta0=theta_rand)
    phi = np.asarray(task.sample_phi(jax.random.PRNGKey(2), 500))
    assert phi.shape == (500, 12) and np.all(np.isfinite(phi))
    xy = phi[:, :6].reshape(-1, 3, 2)
    assert np.all(xy >= np.asarray(TREE_LO)) and np.all(xy <= np.asarray(TREE_HI))
    assert 0.2 < phi[:, 6:10].std() < 0.3 and 0.07 < phi[:, 10:].std() < 0.13
    lp = np.asarray(jax.vmap(task.phi_logprior)(jnp.asarray(phi)))
    assert np.all(np.isfinite(lp))
    outside = phi[0].copy()
    outside[0] = 1.0  # a tree beyond x = -1
    assert float(task.phi_logprior(jnp.asarray(outside))) < float(lp[0]) - 10.0


def test_dynamics_wind_and_moving_trees():
    cfg = DroneConfig("drone_dynamic", 3, 2, render=TINY)
    phi = jnp.asarray([-5.0, 1.0, -4.0, -2.0, -3.0, 3.0, 0.2, -0.1, 0.0, 0.3, 0.05, -0.04])
    xy, vel, wind = split_phi(cfg, phi)
    assert np.allclose(vel[2], 0.0) and np.allclose(vel[0], [0.2, -0.1])
    carry = Carry(jnp.asarray([-10.0, 0.0, 1.0, 0.3]), xy, jnp.zeros((), bool))
    new, d_min = advance(cfg, carry, jnp.asarray([1.0, 0.5]), vel, wind)
    x, y, yaw = -10.0, 0.0, 0.3
    for _ in range(2):
        x, y, yaw = x + (np.cos(yaw) + 0.05) * 0.1, y + (np.sin(yaw) - 0.04) * 0.1, yaw + 0.05
    assert np.allclose(new.state, [x, y, 1.0, yaw], atol=1e-5)
    assert np.allclose(new.trees, xy + 0.2 * vel, atol=1e-6) and not bool(new.done)
    # nearest: the ground 1 m below (walls 3.7 m, trees > 4 m away); d_min = SDF - 0.05
    assert abs(float(d_min) - 0.95) < 0.01
    frozen = Carry(new.state, new.trees, jnp.ones((), bool))
    again, _ = advance(cfg, frozen, jnp.asarray([2.0, 1.0]), vel, wind)
    assert np.allclose(again.state, new.state) and np.allclose(again.trees, new.trees)


def test_collision_costs_more_than_a_clear_flight(net):
    task = make_drone_task("drone_static", theta0=straight_theta(net), render=TINY)
    clear = jnp.asarray([-8.0, 3.9, -6.0, -3.9, -4.0, 3.9, -2.0, -3.9, -1.0, 3.9, 0.0, 0.0])
    blocked = clear.at[4:6].set(jnp.asarray([-5.0, 0.1]))
    sim = jax.jit(jax.vmap(task.simulate, in_axes=(None, 0)))(
        jnp.asarray(straight_theta(net)), jnp.stack([clear, blocked]))
    cost = np.asarray(sim["cost"])
    assert sim["camera_rgb"].shape == (2, 70, 32, 32, 3)
    assert sim["camera_depth"].shape == (2, 70, 32, 32)
    # clear: flies 1.5 m/s along y = 0 and stops on the pad (done at |p - goal| < 0.25)
    assert not bool(sim["collided"][0]) and abs(float(sim["state"][0, -1, 0])) < 0.25
    assert cost[0] < 6.5 < cost[1] and bool(sim["collided"][1])
    assert float(sim["state"][1, -1, 0]) < -5.0 + 0.5  # frozen at the tree


def test_cost_gradient_finite():
    """Gradients of J through the drone's closed loop (wind, a moving tree, collision distance,
    freezing, the landing cost) are finite and reach every phi block. The policy here is linear
    in the pose and does not look (a 1x1 camera): the full CNN + renderer reverse pass took 60 s of
    compile on 2 cores; the conv reverse pass is tested in test_policies, the renderer's in
    test_render, and `make bench` (bench_vision) checks the full drone gradient is finite."""
    blind = RenderConfig(width=1, height=1, march_steps=1, shadow_steps=0, max_dist=50.0)
    cfg = DroneConfig("drone_dynamic", n_trees=1, n_moving=1, horizon=8, substeps=1, render=blind)

    def cost(weights, phi):
        act = lambda t, image, extra, carry: (jnp.tanh(weights @ extra) + jnp.asarray([1.5, 0.0]), ())
        traj = rollout(cfg, act, phi)
        return landing_cost(traj["reward"], traj["state"][-1])

    weights = jnp.zeros((2, 5)).at[1, 1].set(-0.5)      # steer back towards y = 0
    phi = jnp.asarray([-9.2, 0.1, 0.1, -0.2, 0.05, 0.02])  # a tree just ahead of the start
    value, (g_w, g_phi) = jax.jit(jax.value_and_grad(cost, argnums=(0, 1)))(weights, phi)
    assert np.isfinite(float(value)) and np.all(np.isfinite(g_w)) and np.all(np.isfinite(g_phi))
    assert float(jnp.abs(g_w).sum()) > 0
    for block in (g_phi[:2], g_phi[2:4], g_phi[4:]):     # tree xy, tree velocity, wind
        assert float(jnp.abs(block).sum()) > 0


def test_jit_matches_eager(theta_rand):
    task = make_drone_task("drone_static", theta0=theta_rand, render=TINY, horizon=1)
    phi = task.sample_phi(jax.random.PRNGKey(3), 1)[0]
    theta = jnp.asarray(theta_rand)
    jitted = jax.jit(task.simulate)(theta, phi)
    eager = task.simulate(theta, phi)  # op by op (the scan body compiles on its own)
    for k in ("cost", "state", "camera_depth", "camera_rgb", "reward"):
        assert np.allclose(np.asarray(jitted[k]), np.asarray(eager[k]), rtol=1e-4, atol=1e-4), k


def test_theta0_files_missing_or_misshaped(tmp_path, monkeypatch):
    monkeypatch.setattr(weights, "WEIGHTS_DIR", tmp_path)
    with pytest.raises(weights.MissingWeightsError):
        make_drone_task("drone_static")
    weights.save_theta0(weights.weights_path("drone_static"), np.zeros(100, np.float32), {})
    with pytest.raises(ValueError, match="83619"):
        make_drone_task("drone_static")
    with pytest.raises(ValueError):
        make_drone_task("drone_static", theta0=np.zeros(10, np.float32))


def test_pretrain_quick_returns_a_policy():
    from envs.drone.pretrain import pretrain
    theta, info = pretrain("drone_static", jax.random.PRNGKey(0), quick=True)
    assert theta.shape == (83_619,) and theta.dtype == np.float32 and np.all(np.isfinite(theta))
    for k in ("method", "samples", "gradient_steps", "final_train_loss", "failure_rate",
              "mean_cost", "eval_samples"):
        assert k in info
    assert info["samples"] > 0 and 0.0 <= info["failure_rate"] <= 1.0
