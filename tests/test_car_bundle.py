"""The highway_car bundle: policy.onnx against the JAX policy in ONNX Runtime, the scenario
files, and the ROS 2 node's inference core, all without ROS.

One tiny highway_car run (method r0: no gradient compile) is exported once per module.
"""

import ast
import csv
import importlib.util
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hardware_export import BundleError, load_bundle, write_bundle
from hardware_export.car import PARITY_ATOL, car_policy_spec, observations
from hardware_export.onnx_policy import build_car_policy_model, run_onnx

TINY_CAR = ["executor=local", "method=r0", "rounds=1", "steps_per_round=1", "chains=2",
            "quench_rounds=0", "evaluation.test_set_size=4", "tracking.enabled=false",
            "output.progress=false", "output.views=false"]  # views: tests/test_views.py


@pytest.fixture(scope="module")
def car_bundle(tmp_path_factory):
    from pipeline.config import load_config
    from pipeline.coordinator import run_experiment

    root = tmp_path_factory.mktemp("car")
    mp = pytest.MonkeyPatch()
    mp.setenv("RADIUM_PROJECT_DIR", str(root))
    try:
        result = run_experiment(load_config("highway_car", TINY_CAR))
    finally:
        mp.undo()
    return load_bundle(write_bundle(result.run_dir, root / "bundles"))


def test_bundle_lists_the_car_files(car_bundle):
    names = {f["path"] for f in car_bundle.manifest["files"]}
    assert {"policy.onnx", "policy_nominal.onnx", "policy.json", "other_cars.csv",
            "predicted_outcomes.csv", "ros2_policy_node.py"} <= names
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
    assert len(rows) == car_bundle.manifest["scenarios"] * 2 * (steps + 1)
    first = [r for r in rows if r["scenario"] == "0" and r["car"] == "0"]
    assert float(first[0]["time_s"]) == 0.0 and float(first[-1]["time_s"]) == pytest.approx(steps * 0.1)
    assert float(first[0]["x_m"]) == pytest.approx(-3.5)  # spec 6: the first other car's start
    with open(car_bundle.files["predicted_outcomes.csv"]) as fh:
        outcomes = list(csv.DictReader(fh))
    repaired = [o for o in outcomes if o["policy"] == "repaired"]
    np.testing.assert_allclose([float(o["cost"]) for o in repaired],
                               car_bundle.failures["arrays"]["repaired.cost"], rtol=1e-4)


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
    small = node.depth_image_to_metres(image, "16UC1", 12, 16, max_range_m=5.0)
    assert small.shape == (12, 16) and small[0, 0] == 0.0 and small[6, 8] == pytest.approx(1.5)
    with pytest.raises(ValueError, match="encoding"):
        node.depth_image_to_metres(image, "rgb8", 12, 16, 5.0)
    assert node.quaternion_yaw(0, 0, np.sin(0.3), np.cos(0.3)) == pytest.approx(0.6)
    x0, y0 = core.spec["start_state"]["ego_init"][:2]
    np.testing.assert_allclose(core.track_state(1.0, 0.1, 0.0, 1.2), [x0 + 1.0, y0 + 0.1, 0.0, 1.2], atol=1e-6)
    cmd = core.drive_command(2.0, 0.05, speed=1.0)
    assert cmd["speed"] == pytest.approx(1.2) and cmd["steering_angle"] == 0.05
    assert core.finished(core.horizon_s) and not core.finished(0.0)


def test_changed_onnx_byte_is_named(car_bundle, tmp_path):
    import shutil

    copy = tmp_path / "b"
    shutil.copytree(car_bundle.path, copy)
    data = bytearray((copy / "policy.onnx").read_bytes())
    data[len(data) // 2] ^= 0xFF
    (copy / "policy.onnx").write_bytes(bytes(data))
    with pytest.raises(BundleError, match="policy.onnx"):
        load_bundle(copy)
