"""The AV intersection task: layout, priors, crossing geometry, dynamics, cost, theta0 handling.

Why: pins spec 3.5 (dims 53,123 / 30, J* 11, walls, LQR cross traffic, collision-only reward,
J = -softmin + progress) on small render configs and short horizons (whole file ~40 s).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs.weights as weights
from envs.intersection import scene
from envs.intersection import task as itask
from envs.intersection.pretrain import pretrain, rectangle_gap
from envs.render import RenderConfig

SMALL = RenderConfig(width=32, height=32, march_steps=6, shadow_steps=0, max_dist=30.0,
                     hard_min_march=True, scene_top=3.05)
BLIND = RenderConfig(width=1, height=1, march_steps=1, shadow_steps=0, max_dist=30.0)
NET = itask.make_cnn_policy(*itask.POLICY_SPEC)
THETA0 = np.asarray(NET.init(jax.random.key(3)))


@pytest.fixture(scope="module")
def task():
    return itask.make_intersection_task(render=SMALL, horizon=4, theta0=THETA0)


def test_layout(task):
    assert (task.theta_dim, task.phi_dim, task.failure_level) == (53_123, 30, 11.0)
    assert NET.info["embedding"] == 289 and NET.info["mlp_sizes"] == [290, 32, 32, 2]
    assert [b.name for b in task.phi_blocks] == ["southbound_0", "southbound_1", "northbound"]
    assert sum(b.size for b in task.theta_blocks) == 53_123 and len(task.theta_blocks) == 12
    nominal = np.asarray(task.metadata["phi_nominal"]).reshape(3, 5, 2)
    np.testing.assert_allclose(nominal[0, :, 1], [-10, -20, -30, -40, -50])
    np.testing.assert_allclose(nominal[2, :, 1], [10, 20, 30, 40, 50])
    assert np.all(nominal[..., 0] == 0) and task.metadata["image"]["height"] == 32
    with pytest.raises(ValueError, match="53123"):
        itask.make_intersection_task(theta0=np.zeros(10, np.float32))


def test_priors(task):
    phi = np.asarray(task.sample_phi(jax.random.key(0), 4000))
    nominal = itask.nominal_phi()
    assert phi.shape == (4000, 30) and phi.dtype == np.float32 and np.all(np.isfinite(phi))
    np.testing.assert_allclose(phi.mean(0), nominal, atol=0.1)
    np.testing.assert_allclose(phi.var(0), 0.5, rtol=0.1)          # noise_scale = covariance
    lp = jax.vmap(task.phi_logprior)(jnp.asarray(phi[:8]))
    assert np.all(np.isfinite(lp)) and float(task.phi_logprior(jnp.asarray(nominal))) > float(lp.max())
    # mean over the 15 waypoints of the 2-D log-density: one waypoint off by 1 m costs 1/15 of 1 / (2 * 0.5)
    shifted = nominal.copy()
    shifted[0] += 1.0
    diff = float(task.phi_logprior(jnp.asarray(nominal)) - task.phi_logprior(jnp.asarray(shifted)))
    assert diff == pytest.approx(1.0 / 15.0, rel=1e-4)
    theta = np.asarray(task.init_theta(jax.random.key(1), 3))
    assert theta.shape == (3, 53_123) and np.all(theta == THETA0)
    assert float(task.theta_logprior(jnp.asarray(THETA0))) > float(task.theta_logprior(jnp.asarray(THETA0) + 0.5))


def test_walls():
    layout = scene.wall_layout()
    lo, hi = layout[:, 0] - layout[:, 1], layout[:, 0] + layout[:, 1]
    assert layout.shape == (8, 2, 3)
    # every wall lies in a corner block: |x|, |y| within [7.5, 22.5]; inner faces at exactly 7.5
    assert np.allclose(np.minimum(np.abs(lo[:, :2]), np.abs(hi[:, :2])).min(axis=0), 7.5)
    assert np.allclose(np.maximum(np.abs(lo[:, :2]), np.abs(hi[:, :2])).max(axis=0), 22.5)
    assert np.allclose(lo[:, 2], 0.0) and np.allclose(hi[:, 2], 3.0)
    sizes = sorted(tuple(np.round(2 * h[:2], 3)) for h in layout[:, 1])
    assert sizes == [(1.0, 15.0)] * 4 + [(15.0, 1.0)] * 4


def test_cross_traffic_and_gap():
    c = itask.Crossing()
    traj = np.asarray(itask.other_trajectories(c, jnp.asarray(itask.nominal_phi())))
    assert traj.shape == (101, 3, 4)
    np.testing.assert_allclose(traj[:, :, 0], np.broadcast_to([-3.75, -3.75, 3.75], (101, 3)), atol=1e-3)
    assert np.all(np.diff(traj[:, :2, 1], axis=0) < 0) and np.all(np.diff(traj[:, 2, 1]) > 0)
    # the reference trails by 10 m at t = 0 and ends 50 m out: the cars end near it
    np.testing.assert_allclose(traj[-1, :, 1], [-40.0, -30.0, 20.0], atol=2.0)
    gains = itask.other_gains(c)
    assert gains.shape == (3, 2, 4) and np.allclose(gains[0], gains[1]) and not np.allclose(gains[0], gains[2])
    ego = jnp.asarray([0.0, 0.0, 0.0])
    assert float(rectangle_gap(ego, jnp.asarray([10.0, 0.0, 0.0]))) == pytest.approx(10.0 - 4.3, abs=1e-5)
    assert float(rectangle_gap(ego, jnp.asarray([0.0, 5.0, np.pi / 2]))) == pytest.approx(5.0 - 1.4 - 2.15, abs=1e-5)
    assert float(rectangle_gap(ego, jnp.asarray([1.0, 1.0, np.pi / 2]))) < 0


def test_collision_costs_more():
    """Holding 3 m/s slips past the cars on nominal phi; accelerating hits the second southbound
    car (d_min < 0, stop, J > J*); braking never reaches the far side (J > J* by the progress term)."""
    c = itask.Crossing()
    phi = jnp.asarray(itask.nominal_phi())

    @jax.jit
    def run(a):
        out = itask.rollout(c, BLIND, lambda img, ego, k: jnp.stack([a, 0.0]), phi)
        return itask.episode_cost(c, out["reward"], out["ego"][-1, 0]), out

    (j_keep, keep), (j_hit, hit), (j_brake, brake) = (run(jnp.float32(a)) for a in (0.0, 1.0, -0.3))
    assert float(keep["d_min"].min()) > 0 and float(brake["d_min"].min()) > 0
    assert float(hit["d_min"].min()) < 0
    assert float(j_keep) < 11.0 < float(j_hit) and float(j_brake) > 11.0
    assert float(hit["ego"][-1, 0]) < 0.0 and float(keep["ego"][-1, 0]) > 9.0
    # after the crash the state is frozen and the reward is 0
    k = int(np.argmax(np.asarray(hit["done"])))
    assert k < 99 and np.all(np.asarray(hit["reward"][k + 1:]) == 0)
    assert np.all(np.asarray(hit["ego"][k:]) == np.asarray(hit["ego"][k]))
    assert float(hit["reward"][k]) < -5.0


@pytest.fixture(scope="module")
def case(task):
    theta, phi = jnp.asarray(THETA0), task.sample_phi(jax.random.key(5), 1)[0]
    return theta, phi, jax.jit(task.cost)(theta, phi)


# No gradient test here: compiling this scene's reverse pass (8 walls + 3 cars) took 154 s of
# the CI budget. The same envs.road / envs.render gradient path is tested on the highway task
# (tests/test_highway_tasks.py) and against finite differences in tests/test_render.py.


def test_simulate_and_jit(task, case):
    theta, phi, value = case
    out = jax.jit(task.simulate)(theta, phi)
    assert out["camera_depth"].shape == (4, 32, 32) and out["camera_rgb"].shape == (4, 32, 32, 3)
    rgb, depth = np.asarray(out["camera_rgb"]), np.asarray(out["camera_depth"])
    assert rgb.min() >= 0 and rgb.max() <= 1 and 0 <= depth.min() and depth.max() <= 30.0
    assert depth.max() > 1.0  # it sees the ground / walls ahead
    assert out["ego"].shape == (4, 4) and out["others"].shape == (4, 3, 4) and out["reward"].shape == (4,)
    assert float(out["cost"]) == pytest.approx(float(value), rel=1e-5)  # jit(cost) == simulate's
    # (jit against op-by-op execution is checked on the highway, drone and grasp tasks: the same
    # renderer, road and network code, and one compile of this scene less)


def test_pretrain_quick():
    theta, info = pretrain("intersection", jax.random.key(0), quick=True)
    assert theta.shape == (53_123,) and theta.dtype == np.float32 and np.all(np.isfinite(theta))
    for k in ("method", "frames", "gd_steps", "final_loss", "test_n", "test_failure_rate", "test_mean_cost"):
        assert k in info
    assert 0.0 <= info["test_failure_rate"] <= 1.0 and np.isfinite(info["final_loss"])
    cal = info["calibration"]  # the bias shift was searched on its own draws, and is the one used
    assert 1 <= len(cal["trace"]) <= 2 and cal["trace"][0][0] == 0.0 and cal["draws"] == 2
    assert [info["accel_bias_shift"], cal["failure_rate"]] in cal["trace"]
    with pytest.raises(ValueError, match="intersection"):
        pretrain("highway", jax.random.key(0), quick=True)


def test_theta0_file_errors(tmp_path, monkeypatch):
    monkeypatch.setattr(weights, "WEIGHTS_DIR", tmp_path)
    with pytest.raises(weights.MissingWeightsError, match="make pretrain"):
        itask.make_intersection_task()
    weights.save_theta0(weights.weights_path("intersection"), np.zeros(100, np.float32), {})
    with pytest.raises(ValueError, match="53123"):
        itask.make_intersection_task()
    weights.save_theta0(weights.weights_path("intersection"), THETA0, {"method": "test"})
    t = itask.make_intersection_task(render=SMALL, horizon=2)
    assert np.all(np.asarray(t.init_theta(jax.random.key(0), 1))[0] == THETA0)


def test_test_set_batch_shares_the_policy_and_equals_the_per_sample_costs(task):
    """The evaluator's J of one policy (Task.policy_costs, the shared-weight batch) equals J
    sample by sample: same task, same costs, only the batching differs."""
    assert task.policy_batch is not None and task.cost_grid is None
    phis = task.sample_phi(jax.random.key(5), 3)
    theta = jnp.asarray(THETA0)
    batched = np.asarray(jax.jit(task.policy_costs)(theta, phis))
    single = np.asarray([jax.jit(task.cost)(theta, p) for p in phis])
    assert batched.shape == (3,) and np.all(np.isfinite(batched))
    np.testing.assert_allclose(batched, single, rtol=1e-5, atol=1e-5)
