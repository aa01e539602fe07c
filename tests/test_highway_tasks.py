"""The AV highway tasks (highway, highway_car) and the shared road pieces (envs.road).

Why: pins the spec's dims (phi 20 / 24, CNN 53,123, car MLP 8,354 + 12 plan), priors, J*, the
closed loop's physics (a rear-end collision costs more than a clear road) and the theta0 files.
Small render configs and short horizons keep compiles cheap; one gradient test on a reduced scene.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs import road, weights
from envs.highway import policy as pol
from envs.highway.pretrain import pretrain, quick_car_task
from envs.highway.task import make_highway_task
from envs.render import RenderConfig
from envs.vehicles import Bicycle, linear_interpolate, lqr_gain

CAR_RENDER = RenderConfig(width=16, height=12, march_steps=8, shadow_steps=0, max_dist=5.0,
                          scene_top=0.3, hard_min_march=True, hit_tol=2e-3, t_min=1e-3)
KEY = jax.random.PRNGKey(0)


def _car_theta(mlp_scale: float = 0.0):
    theta = pol.car_base_theta(KEY)
    return theta.at[12:].multiply(mlp_scale)


def _nominal(task):
    return jnp.asarray(task.metadata["nominal_waypoints"], jnp.float32).reshape(-1)


def test_dims_parameter_counts_and_metadata():
    hw = make_highway_task("highway", theta0=np.zeros(53_123, np.float32))
    assert (hw.theta_dim, hw.phi_dim, hw.failure_level) == (53_123, 20, 7.5)
    assert hw.metadata["network"]["embedding"] == 289
    car = make_highway_task("highway_car", theta0=_car_theta())
    assert (car.theta_dim, car.phi_dim, car.failure_level) == (8_366, 24, 2.2)
    lay = pol.car_policy_layout()
    assert lay["mlp_params"] == 8_354 and lay["plan_slice"] == (0, 12)
    assert [l["shape"] for l in lay["mlp_layers"]] == [[192, 32], [32, 32], [32, 32], [32, 2]]
    assert [b.name for b in car.phi_blocks] == ["car_0", "car_1"]
    assert car.metadata["render"]["width"] == 16 and car.metadata["render"]["height"] == 12
    np.testing.assert_allclose(np.degrees(hw.metadata["camera"]["vfov_rad"]), 90.0, atol=1e-4)


def test_priors():
    for name, theta, std in (("highway", np.zeros(53_123, np.float32), 1.0),
                             ("highway_car", _car_theta(), np.sqrt(0.05))):
        task = make_highway_task(name, theta0=theta)
        phi = np.asarray(task.sample_phi(KEY, 2000))
        assert np.all(np.isfinite(phi))
        np.testing.assert_allclose(phi.mean(0), _nominal(task), atol=5 * std / np.sqrt(2000))
        np.testing.assert_allclose(phi.std(0), std, rtol=0.1)
        lp_nom, lp_far = task.phi_logprior(_nominal(task)), task.phi_logprior(_nominal(task) + std)
        # mean over waypoints of the 2-D log-density: one std off in x and y lowers it by 1
        np.testing.assert_allclose(lp_nom - lp_far, 1.0, rtol=1e-5)
        th0 = task.init_theta(KEY, 3)
        assert th0.shape == (3, task.theta_dim) and np.all(th0 == th0[0])
        assert task.theta_logprior(th0[0]) > task.theta_logprior(th0[0] + 0.5)


def test_road_pieces():
    car = Bicycle()
    init = jnp.asarray([[-90.0, -3.0, 0.0, 7.0]])
    wp = jnp.asarray([[[10.0 * (i + 1), 0.0] for i in range(5)]])
    states = road.track_waypoints_rollout(car, lqr_gain(car, 0.0, 8.5), init, wp, 60)
    assert states.shape == (61, 1, 4)
    np.testing.assert_allclose(states[:, 0, 1], -3.0, atol=1e-5)       # straight: stays in lane
    assert 30.0 < float(states[-1, 0, 0] - init[0, 0]) < 60.0
    objs = road.walls((-8.0, 8.0), (100.0, 0.5, 1.5), 0.3) + (road.car(jnp.asarray([-90.0, -3, 0])),)
    far = road.collision_distance(objs, jnp.asarray([-100.0, -3.0, 0.0]), 4.3, 2.8, 1.075)
    np.testing.assert_allclose(far, 3.1, atol=1e-3)                    # corner 2.8/2 from y=-3 to -7.5
    # same-lane rear-end: the corners lie on the other car's side faces (d = 0, reward -P_c / 2);
    # a 0.1 m lateral offset puts one corner inside (d < 0: done)
    np.testing.assert_allclose(
        road.collision_distance(objs, jnp.asarray([-93.0, -3.0, 0.0]), 4.3, 2.8, 1.075), 0.0, atol=1e-6)
    assert road.collision_distance(objs, jnp.asarray([-93.0, -2.9, 0.0]), 4.3, 2.8, 1.075) < -0.05
    r = jnp.asarray([1.0, 0.5, -2.0])
    np.testing.assert_allclose(road.softmin_cost(r, 0.5), 2 * np.log(np.exp(-0.5 * r).sum()), rtol=1e-6)
    np.testing.assert_allclose(road.collision_reward(jnp.asarray(0.0), 10.0), -5.0)
    old, new = (jnp.ones(2), jnp.zeros(())), (jnp.zeros(2), jnp.ones(()))
    assert float(road.freeze(jnp.asarray(True), old, new)[1]) == 0.0


def test_car_policy_action_bounds_and_braking():
    theta = _car_theta()
    ego = jnp.asarray(pol.EGO_INIT, jnp.float32)
    clear = jnp.zeros((12, 16))                      # all missing -> 1.0 m: no braking
    close = jnp.full((12, 16), 0.5)                  # obstacle at 0.5 m: brake
    u_clear = pol.car_policy_action(theta, clear, ego, 0.0)
    u_close = pol.car_policy_action(theta, close, ego, 0.0)
    assert u_clear.shape == (2,)
    np.testing.assert_allclose(u_close[0] - u_clear[0], max(-2.5, -2.0 - float(u_clear[0])), atol=1e-5)
    plan = jnp.asarray(pol.CAR_BASE_PLAN)
    for t in (-0.5, 0.0, 0.13, 0.5, 0.97, 1.0, 2.0):        # the export-friendly interpolation
        np.testing.assert_allclose(pol.hat_interpolate(plan, t),
                                   linear_interpolate(plan, jnp.asarray(t)), atol=1e-6)
    wild = pol.car_policy_action(theta.at[12:].set(3.0), jnp.full((12, 16), jnp.nan), ego, 0.7)
    assert np.all(np.isfinite(wild)) and abs(float(wild[0])) <= 2.0 and abs(float(wild[1])) <= 0.1 + 1e-6


def test_collision_costs_more_and_jit_matches_eager():
    """The base plan with a zero MLP rear-ends the slow car 1 on nominal waypoints (J > J*);
    when both cars drive 3x further they stay ahead (J < J*)."""
    task = make_highway_task("highway_car", theta0=_car_theta(), render=CAR_RENDER)
    nominal = _nominal(task)
    clear = nominal.reshape(2, 6, 2).at[:, :, 0].multiply(3.0).reshape(-1)
    sim = jax.jit(task.simulate)
    hit, free = sim(task.init_theta(KEY, 1)[0], nominal), sim(task.init_theta(KEY, 1)[0], clear)
    assert bool(hit["collided"]) and float(hit["cost"]) > task.failure_level
    assert not bool(free["collided"]) and float(free["cost"]) < task.failure_level
    assert hit["camera_depth"].shape == (60, 12, 16) and hit["ego"].shape == (60, 4)
    assert np.all(np.asarray(hit["reward"])[np.argmax(np.asarray(hit["done"])) + 1:] == 0.0)
    short = make_highway_task("highway_car", theta0=_car_theta(0.5), render=CAR_RENDER, horizon=2)
    phi, theta = short.sample_phi(KEY, 1)[0], short.init_theta(KEY, 1)[0]
    jitted = jax.jit(short.cost)(theta, phi)
    with jax.disable_jit():
        eager = short.cost(theta, phi)
    np.testing.assert_allclose(jitted, eager, rtol=1e-5)


def test_highway_rgbd_simulate_shapes():
    task = make_highway_task("highway", theta0=np.zeros(53_123, np.float32), horizon=2,
                             render=RenderConfig(width=32, height=32, march_steps=8,
                                                 shadow_steps=0, scene_top=3.0))
    out = jax.jit(task.simulate)(task.init_theta(KEY, 1)[0], task.sample_phi(KEY, 1)[0])
    assert out["camera_rgb"].shape == (2, 32, 32, 3) and out["camera_depth"].shape == (2, 32, 32)
    rgb = np.asarray(out["camera_rgb"])
    assert np.all((rgb >= 0) & (rgb <= 1)) and np.isfinite(float(out["cost"]))
    assert float(out["camera_depth"][0].max()) > 5.0       # sees the car 10 m ahead / the road


def test_gradient_finite_wrt_theta_and_phi():
    """Reduced scene (one other car just ahead, 3 steps) to keep the trace small; the same jitted
    gradient serves pretrain(quick=True) below."""
    task, value_and_grad = quick_car_task()
    theta, phi = _car_theta(0.5), _nominal(task)
    cost, (g_theta, g_phi) = value_and_grad(theta, phi)
    assert np.isfinite(float(cost))
    assert np.all(np.isfinite(g_theta)) and np.all(np.isfinite(g_phi))
    assert float(jnp.abs(g_theta[:12]).sum()) > 0.0 and float(jnp.abs(g_phi).sum()) > 0.0


def test_pretrain_quick_sizes():
    theta, info = pretrain("highway_car", KEY, quick=True)
    assert theta.shape == (8_366,) and np.all(np.isfinite(theta))
    assert {"method", "final_loss", "failure_rate", "mean_cost", "test_n"} <= set(info)


def test_theta0_files(tmp_path, monkeypatch):
    monkeypatch.setattr(weights, "WEIGHTS_DIR", tmp_path)
    with pytest.raises(weights.MissingWeightsError):
        make_highway_task("highway_car")
    weights.save_theta0(weights.weights_path("highway_car"), np.zeros(5, np.float32), {})
    with pytest.raises(ValueError, match="shape"):
        make_highway_task("highway_car")
    weights.save_theta0(weights.weights_path("highway_car"), np.asarray(_car_theta()), {"method": "t"})
    assert make_highway_task("highway_car").theta_dim == 8_366
    with pytest.raises(ValueError):
        make_highway_task("highway", theta0=np.zeros(7, np.float32))


def test_make_pretrain_check_compares_with_the_shipped_file(tmp_path, monkeypatch, capsys):
    """`make pretrain CHECK=1`: retrains into a temporary file, leaves the shipped file alone and
    reports whether theta is reproduced bit for bit (quick highway_car: deterministic on CPU).
    A quick run without --out or --check is refused: it would replace the shipped weights."""
    from pipeline.cli import main
    from pipeline.pretrain import compare_theta0
    monkeypatch.setattr(weights, "WEIGHTS_DIR", tmp_path)
    shipped = weights.weights_path("highway_car")
    args = ["pretrain", "highway_car", "--quick", "--no-tracking"]
    assert main(args + ["--check"]) == 2                      # nothing shipped to compare with
    assert "ships no weights file" in capsys.readouterr().err and not shipped.exists()
    assert main(args) == 2                                    # --quick never replaces the shipped file
    assert "--quick trains a throw-away policy" in capsys.readouterr().err and not shipped.exists()
    assert main(args + ["--out", str(shipped)]) == 0 and shipped.is_file()
    before = shipped.read_bytes()
    assert main(args + ["--check"]) == 0
    out = capsys.readouterr().out
    assert "check: reproduced" in out and "(0 of 8366 entries differ)" in out
    assert shipped.read_bytes() == before and sorted(p.name for p in tmp_path.iterdir()) == [shipped.name]

    theta, info = weights.load_theta0("highway_car", 8_366)
    theta[100] = np.nextafter(theta[100], np.float32(np.inf))  # one ulp
    weights.save_theta0(tmp_path / "moved.npz", theta, info)
    result = compare_theta0(tmp_path / "moved.npz", shipped)
    assert not result["reproduced"] and result["differing_entries"] == 1
    assert 0 < result["max_abs_diff"] < 1e-6
