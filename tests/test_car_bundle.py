"""The highway_car bundle: policy.onnx against the JAX policy in ONNX Runtime, the scenario
files, and the ROS 2 node's inference core, all without ROS.

One tiny highway_car run (method r0: no gradient compile) is exported once per test process
(bundle_helpers.tiny_car_bundle).
"""

import ast
import csv
import importlib.util
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from bundle_helpers import tiny_car_bundle
from hardware_export import BundleError, load_bundle
from hardware_export.car import PARITY_ATOL, car_policy_spec, observations
from hardware_export.onnx_policy import build_car_policy_model, run_onnx


@pytest.fixture(scope="module")
def car_bundle():
    return load_bundle(tiny_car_bundle()[1])


def test_bundle_lists_the_car_files(car_bundle):
    names = {f["path"] for f in car_bundle.manifest["files"]}
    assert {"policy.onnx", "policy_nominal.onnx", "policy.json", "other_cars.csv",
            "predicted_outcomes.csv", "outcome_rule.json", "ros2_policy_node.py",
            "prior_sample.parquet"} <= names
    assert car_bundle.manifest["target"] == "f1tenth_car"
    side = car_bundle.json("policy.json")
    assert [i["name"] for i in side["inputs"]] == ["depth", "ego_state", "progress"]
    assert side["control_rate_hz"] == 10.0 and side["opset"] == 17
    assert max(side["parity"]["max_abs_error"].values()) <= PARITY_ATOL


def test_onnx_matches_jax_on_every_closed_loop_observation(car_bundle):
    """Independent of the exporter's own check: ONNX Runtime vs car_policy_action (JAX) on the
    observations stored in failures.parquet, for the repaired and the nominal policy."""
    from envs import make_task
    from envs.highway.policy import car_policy_action

    task = make_task("highway_car")
    f = car_bundle.failures
    thetas = {"policy.onnx": car_bundle.theta}
    from hardware_export.bundle import nominal_theta
    thetas["policy_nominal.onnx"] = nominal_theta(task, car_bundle.manifest["config"])
    prefix = {"policy.onnx": "repaired", "policy_nominal.onnx": "nominal"}
    for name, theta in thetas.items():
        sim = {k: f["arrays"][f"{prefix[name]}.{k}"] for k in ("ego", "camera_depth", "action")}
        obs = observations(sim, task.metadata["ego_init"])
        s, t = obs["ego_state"].shape[:2]
        depth = obs["depth"].reshape(s * t, 12, 16)
        ego = obs["ego_state"].reshape(s * t, 4)
        prog = np.tile(obs["progress"], s)
        onnx_actions = run_onnx(car_bundle.files[name], depth, ego, prog)
        jax_actions = jax.vmap(car_policy_action, (None, 0, 0, 0))(jnp.asarray(theta), depth, ego, prog)
        np.testing.assert_allclose(onnx_actions, np.asarray(jax_actions), atol=PARITY_ATOL, rtol=0)
        np.testing.assert_allclose(onnx_actions, sim["action"].reshape(s * t, 2), atol=PARITY_ATOL, rtol=0)


def test_onnx_handles_missing_depth_and_wraps_yaw():
    from envs.highway.policy import car_base_theta, car_policy_action

    theta = np.array(car_base_theta(jax.random.PRNGKey(3)))
    theta[12:] *= 4.0  # a residual large enough to matter
    model = build_car_policy_model(theta, car_policy_spec()).SerializeToString()
    rng = np.random.default_rng(0)
    depth = rng.uniform(0.2, 3.0, (6, 12, 16)).astype(np.float32)
    depth[0, :2] = 0.0
    depth[1, 5, 5] = np.nan
    depth[2, 3, :] = np.inf
    ego = np.array([[-5.0, -0.4, 0.1, 1.4], [-4.0, -0.2, 2 * np.pi + 0.05, 1.5],
                    [-3.0, 0.0, -3.0, 1.2], [0.0, 0.4, 3.1, 0.8], [2.0, 0.5, -0.2, 0.0],
                    [4.0, -0.5, 0.0, 2.5]], np.float32)
    prog = np.array([0.0, 0.2, 0.5, 0.77, 1.0, 1.3], np.float32)
    out = run_onnx(model, depth, ego, prog)
    ref = jax.vmap(car_policy_action, (None, 0, 0, 0))(jnp.asarray(theta), depth, ego, prog)
    np.testing.assert_allclose(out, np.asarray(ref), atol=1e-5, rtol=0)
    with pytest.raises(ValueError, match="needs"):
        build_car_policy_model(theta[:-1], car_policy_spec())


def test_scenario_and_outcome_files(car_bundle):
    with open(car_bundle.files["other_cars.csv"]) as fh:
        rows = list(csv.DictReader(fh))
    steps = car_bundle.failures["arrays"]["repaired.ego"].shape[1]
    n_fail, n_prior = car_bundle.manifest["scenarios"], car_bundle.manifest["prior_scenarios"]
    assert n_prior == 20
    assert len(rows) == (n_fail + n_prior) * 2 * (steps + 1)
    first = [r for r in rows if r["scenario"] == "0" and r["car"] == "0"]
    assert float(first[0]["time_s"]) == 0.0 and float(first[-1]["time_s"]) == pytest.approx(steps * 0.1)
    assert float(first[0]["x_m"]) == pytest.approx(-3.5)  # the first other car's start
    labels = {(int(r["scenario"]), r["kind"], int(r["index"])) for r in rows}
    assert labels == ({(i, "predicted_failure", i) for i in range(n_fail)}
                      | {(n_fail + i, "prior_sample", i) for i in range(n_prior)})
    # the other cars' own trajectories, whatever the ego does
    from envs import make_task
    from envs.highway.task import _config, others_trajectory

    cfg = _config("highway_car")
    phis = np.concatenate([car_bundle.failures["phi"], car_bundle.prior["phi"]])
    expected = np.stack([np.asarray(others_trajectory(cfg, jnp.asarray(phi))) for phi in phis])
    np.testing.assert_allclose(_csv_states(rows, *expected.shape[:3]), expected, atol=1e-5, rtol=0)
    assert car_bundle.json("policy.json")["steps"] == steps
    rng = car_bundle.json("policy.json")["depth_range"]
    assert rng["max_range_m"] == make_task("highway_car").metadata["render"]["max_dist"] == 5.0
    assert rng["miss_value_m"] == 0.0 and np.shape(rng["depth_limit_m"]) == (12, 16)
    with open(car_bundle.files["predicted_outcomes.csv"]) as fh:
        outcomes = list(csv.DictReader(fh))
    assert len(outcomes) == 2 * (n_fail + n_prior)
    level = car_bundle.manifest["failure_level"]
    for policy in ("repaired", "nominal"):
        mine = [o for o in outcomes if o["policy"] == policy]
        assert [(int(o["scenario"]), o["kind"], int(o["index"])) for o in mine] == sorted(labels)
        for kind, rows_of in (("predicted_failure", car_bundle.failures),
                              ("prior_sample", car_bundle.prior)):
            sim = rows_of["arrays"]
            these = [o for o in mine if o["kind"] == kind]
            np.testing.assert_allclose([float(o["cost"]) for o in these], sim[f"{policy}.cost"],
                                       rtol=1e-4, atol=1e-5)
            assert [int(o["failure"]) for o in these] == list((sim[f"{policy}.cost"] > level).astype(int))
            assert [int(o["collided"]) for o in these] == list(sim[f"{policy}.collided"].astype(int))


def test_the_prior_sample_is_reproducible_from_the_seed(car_bundle):
    """prior_sample.parquet holds task.sample_phi under the documented fixed key of the run's
    seed (not the run's test set); the README says how to draw it."""
    from envs import make_task
    from hardware_export.bundle import PRIOR_SAMPLE_STREAM, prior_sample
    from radium_core.keys import init_keys

    task = make_task("highway_car")
    seed = car_bundle.manifest["seed"]
    phis = car_bundle.prior["phi"]
    np.testing.assert_array_equal(phis, prior_sample(task, seed, 20))
    key = jax.random.fold_in(jax.random.PRNGKey(seed), PRIOR_SAMPLE_STREAM)
    np.testing.assert_array_equal(phis, np.asarray(task.sample_phi(key, 20), np.float32))
    test_set = np.asarray(task.sample_phi(init_keys(seed).test_set, 20), np.float32)
    assert not np.allclose(phis, test_set)
    assert not np.allclose(phis, prior_sample(task, seed + 1, 20))
    readme = (car_bundle.path / "README.md").read_text()
    assert car_bundle.manifest["prior_sample"]["draw"] in readme
    assert f"fold_in(jax.random.PRNGKey({seed}), {PRIOR_SAMPLE_STREAM})" in readme


def test_a_car_bundle_must_list_its_prior_sample(car_bundle, tmp_path):
    import shutil

    from hardware_export.atomic import write_json
    from hardware_export.bundle import MANIFEST

    copy = shutil.copytree(car_bundle.path, tmp_path / "b")
    manifest = json.loads((copy / MANIFEST).read_text())
    manifest["files"] = [f for f in manifest["files"] if f["path"] != "prior_sample.parquet"]
    write_json(copy / MANIFEST, manifest)
    with pytest.raises(BundleError, match=r"prior_sample\.parquet: present but not listed"):
        load_bundle(copy)


def _csv_states(rows, scenarios, times, cars):
    """other_cars.csv rows -> (scenarios, times, cars, 4) [x, y, yaw, v]."""
    out = np.full((scenarios, times, cars, 4), np.nan)
    per = {}
    for r in rows:
        per.setdefault((int(r["scenario"]), int(r["car"])), []).append(
            [float(r[k]) for k in ("x_m", "y_m", "yaw_rad", "v_mps")])
    for (s, c), states in per.items():
        out[s, :, c] = states
    return out


def test_other_cars_csv_keeps_driving_after_an_ego_collision(tmp_path):
    """The closed loop freezes the other cars with the ego once it is done; other_cars.csv must
    hold their policy-independent trajectories over the whole horizon (car 0 swerves into the
    ego's overtaking lane: the highway_car policy collides at step 25 of 60)."""
    from envs import make_task
    from envs.highway.task import _config, others_trajectory
    from hardware_export.bundle import BundleContext, simulate_scenarios
    from hardware_export.car import CarTarget

    task = make_task("highway_car")
    cfg = _config("highway_car")
    theta = np.asarray(task.init_theta(jax.random.PRNGKey(0), 1), np.float32)[0]
    way = np.asarray(cfg.nominal_waypoints, np.float32)                 # (car, point, xy)
    way[0, 1:, 1] = 0.6 * np.minimum(1.0, np.arange(1, 6) / 2)          # car 0 swerves left
    phis = way.reshape(1, -1)
    sims = simulate_scenarios(task, {"repaired": theta}, phis)
    done = np.asarray(sims["repaired"]["done"][0])
    assert done.any() and np.flatnonzero(done)[0] < cfg.horizon - 10, "no early collision"
    assert bool(sims["repaired"]["collided"][0])
    expected = np.asarray(others_trajectory(cfg, jnp.asarray(phis[0])))[None]  # (1, T + 1, 2, 4)
    frozen = np.abs(sims["repaired"]["others"] - expected[:, 1:]).max()
    assert frozen > 1.0  # the rollout's own `others` stop at the collision

    ctx = BundleContext(tmp_path, {}, task, {"repaired": theta}, {"phi": phis}, sims)
    CarTarget()._write_scenarios(ctx, tmp_path / "other_cars.csv")
    with open(tmp_path / "other_cars.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 2 * (cfg.horizon + 1)
    times = [float(r["time_s"]) for r in rows if r["car"] == "0"]
    np.testing.assert_allclose(times, 0.1 * np.arange(cfg.horizon + 1), atol=1e-9)
    np.testing.assert_allclose(_csv_states(rows, 1, cfg.horizon + 1, 2), expected, atol=1e-5, rtol=0)


def _load_node(car_bundle):
    path = car_bundle.files["ros2_policy_node.py"]
    spec = importlib.util.spec_from_file_location("ros2_policy_node", path)
    node = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(node)
    return node


@pytest.mark.parametrize("camera_height", [0.3, 0.4])
def test_node_maps_far_returns_like_the_simulator_camera(car_bundle, camera_height):
    """A depth frame of the track with returns beyond the simulator's range (rendered with a
    30 m range; the camera raised so the ground near the horizon lies past 5 m along the ray):
    the node's preprocessing gives exactly the simulator's 5 m observation (misses = 0, not 5 m
    and not a cut on depth alone), and ONNX on it gives the JAX policy's action there."""
    import dataclasses

    from envs.highway.policy import car_policy_action
    from envs.highway.task import _config, observe

    node = _load_node(car_bundle)
    core = node.PolicyCore(str(car_bundle.files["policy.onnx"]))
    cfg = dataclasses.replace(_config("highway_car"), camera_height=camera_height)
    far = dataclasses.replace(cfg, render=dataclasses.replace(cfg.render, max_dist=30.0))
    ego = jnp.asarray([-4.0, -0.3, 0.05, 1.5], jnp.float32)
    others = jnp.asarray(cfg.others_init, jnp.float32)
    sim_depth = np.asarray(observe(cfg, ego, others)[0])
    frame = np.asarray(observe(far, ego, others)[0])
    beyond = (frame > 0) & (sim_depth == 0)
    assert beyond.sum() >= 3  # returns the simulator's camera does not see
    small = core.preprocess(frame, "32FC1")
    np.testing.assert_array_equal(small, sim_depth)
    np.testing.assert_array_equal(small[~beyond], frame[~beyond])  # nearer returns unchanged
    clipped = np.where(frame > 0, np.minimum(frame, 5.0), 0.0)     # the old preprocessing
    progress = 0.3
    a = core.act(small, np.asarray(ego), elapsed_s=progress * core.horizon_s)
    ref = car_policy_action(jnp.asarray(car_bundle.theta), jnp.asarray(sim_depth), ego,
                            jnp.float32(progress))
    np.testing.assert_allclose(a, np.asarray(ref), atol=PARITY_ATOL)
    old = core.act(clipped, np.asarray(ego), elapsed_s=progress * core.horizon_s)
    assert np.abs(np.subtract(old, a)).max() > 1e-3  # the 5 m clip gave another action


def test_node_drops_returns_from_above_the_scene_like_the_simulator_camera(car_bundle):
    """The simulated scene ends at render.scene_top (0.3 m): above it is sky. A real camera sees
    the room there (a wall 1 m ahead, everywhere): the node keeps the wall's returns below 0.3 m
    and makes those above it no return, by the point's height along each pixel's own ray."""
    from envs import make_task
    from envs.render.camera import camera_rays
    from envs.road import mounted_camera

    node = _load_node(car_bundle)
    core = node.PolicyCore(str(car_bundle.files["policy.onnx"]))
    meta = make_task("highway_car").metadata
    cam, render = meta["camera"], meta["render"]
    camera = mounted_camera(jnp.zeros(4, jnp.float32), cam["mount_forward_m"], cam["height_m"],
                            cam["vfov_rad"], cam["pitch_down_rad"])
    origin, dirs, forward = camera_rays(camera, 16, 12)
    cos = sum(np.asarray(dirs[i]) * float(forward[i]) for i in range(3))
    wall = np.full((12, 16), 1.0, np.float32)                        # depth along the axis
    height = float(origin[2]) + (wall / cos) * np.asarray(dirs[2])   # of each pixel's point
    above = height >= render["scene_top"]
    assert 0 < above.sum() < above.size
    small = core.preprocess(wall, "32FC1")
    np.testing.assert_array_equal(small[above], 0.0)
    np.testing.assert_array_equal(small[~above], 1.0)


def test_ros2_node_core_without_ros(car_bundle):
    path = car_bundle.files["ros2_policy_node.py"]
    tree = ast.parse(path.read_text())
    top_imports = {a.name.split(".")[0] for n in tree.body if isinstance(n, ast.Import) for a in n.names}
    top_imports |= {n.module.split(".")[0] for n in tree.body if isinstance(n, ast.ImportFrom)}
    assert "rclpy" not in top_imports and "onnxruntime" not in top_imports
    spec = importlib.util.spec_from_file_location("ros2_policy_node", path)
    node = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(node)
    core = node.PolicyCore(str(car_bundle.files["policy.onnx"]))
    sim = {k: car_bundle.failures["arrays"][f"repaired.{k}"] for k in ("ego", "camera_depth", "action")}
    obs = observations(sim, core.spec["start_state"]["ego_init"])
    for k in (0, 7, 30):
        a = core.act(obs["depth"][0, k], obs["ego_state"][0, k], elapsed_s=0.1 * k)
        np.testing.assert_allclose(a, sim["action"][0, k], atol=PARITY_ATOL)
    # a RealSense-like 16UC1 millimetre image, 480 x 640, with a hole
    image = np.full((480, 640), 1500, np.uint16)
    image[:40] = 0
    small = core.preprocess(image, "16UC1")
    assert small.shape == (12, 16) and small[0, 0] == 0.0 and small[6, 8] == pytest.approx(1.5)
    with pytest.raises(ValueError, match="encoding"):
        core.preprocess(image, "rgb8")
    # returns at or beyond the simulated camera's range (5 m along the pixel's ray, or above
    # the scene slab) -> no return
    limit = core.depth_limit
    assert limit.shape == (12, 16) and 0.0 < limit.min() < limit.max() < 5.0
    far = np.asarray(obs["depth"][0, 7], np.float32).copy()
    seen = far > 0
    assert seen.any() and not seen.all()
    far[~seen] = (limit[~seen] + np.linspace(1e-5, 4.0, (~seen).sum())).astype(np.float32)
    far.flat[np.flatnonzero(~seen)[::2]] = 7.5
    mapped = node.depth_image_to_metres(far, "32FC1", 12, 16, limit, core.miss_value)
    np.testing.assert_array_equal(mapped, obs["depth"][0, 7])
    np.testing.assert_allclose(core.act(mapped, obs["ego_state"][0, 7], 0.7), sim["action"][0, 7],
                               atol=PARITY_ATOL)
    assert node.quaternion_yaw(0, 0, np.sin(0.3), np.cos(0.3)) == pytest.approx(0.6)
    x0, y0 = core.spec["start_state"]["ego_init"][:2]
    np.testing.assert_allclose(core.track_state(1.0, 0.1, 0.0, 1.2), [x0 + 1.0, y0 + 0.1, 0.0, 1.2], atol=1e-6)
    cmd = core.drive_command(2.0, 0.05, speed=1.0)
    assert cmd["speed"] == pytest.approx(1.2) and cmd["steering_angle"] == 0.05
    # the node applies all `steps` actions, the last at t = horizon_s (late timer ticks too)
    steps = core.steps
    assert steps == sim["action"].shape[1] == 60 and (steps - 1) * core.dt == pytest.approx(core.horizon_s)
    fresh = node.PolicyCore(str(car_bundle.files["policy.onnx"]))
    commands = [fresh.tick(obs["depth"][0, min(k, steps - 1)], obs["ego_state"][0, min(k, steps - 1)],
                           elapsed_s=k * fresh.dt + 0.004) for k in range(steps + 3)]
    assert all(c is not None for c in commands[:steps]) and commands[steps:] == [None] * 3
    assert fresh.finished() and fresh.actions_sent == steps
    last = commands[steps - 1]
    np.testing.assert_allclose([last["acceleration"], last["steering_angle"]], sim["action"][0, -1],
                               atol=PARITY_ATOL)


def test_changed_onnx_byte_is_named(car_bundle, tmp_path):
    import shutil

    copy = tmp_path / "b"
    shutil.copytree(car_bundle.path, copy)
    data = bytearray((copy / "policy.onnx").read_bytes())
    data[len(data) // 2] ^= 0xFF
    (copy / "policy.onnx").write_bytes(bytes(data))
    with pytest.raises(BundleError, match="policy.onnx"):
        load_bundle(copy)
