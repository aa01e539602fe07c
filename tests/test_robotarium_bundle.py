"""The Robotarium bundle of search3v5: main.py in the Robotarium's own simulator, and the analysis.

The simulator is PyPI's `robotarium-python-simulator` (import package `rps`, the older API with
`call_at_scripts_end`; pinned in requirements-dev.lock). main.py runs headless in a subprocess, as
it would be uploaded; the current API (keyword-only constructor, `debug()`, renamed barrier
functions) is exercised in-process through a thin stand-in built on the same simulator.
"""

import ast
import importlib.util
import json
import os
import subprocess
import sys
import types

import numpy as np
import pytest
from bundle_helpers import tiny_search_bundle

from hardware_export import load_bundle
from hardware_export.robotarium import (BOUNDARY, MAX_LINEAR_VELOCITY, REFERENCE_SPEED_LIMIT,
                                        max_speed)
from hardware_export.robotarium_analyze import analyze
from hardware_export.robotarium_analyze import main as analyze_main

rps = pytest.importorskip("rps.robotarium", reason="the Robotarium simulator (robotarium-python-"
                          "simulator in requirements-dev.lock) is not installed")

ITERATIONS = 400  # of the ~1100 a whole game takes: enough for the robots to meet and cross
ALLOWED_IMPORTS = {"argparse", "json", "os", "sys", "numpy", "scipy", "rps"}


@pytest.fixture(scope="module")
def bundle():
    return load_bundle(tiny_search_bundle()[1])


@pytest.fixture(scope="module")
def simulator_run(bundle, tmp_path_factory):
    """main.py run headless in the Robotarium simulator, from a folder holding only the bundle."""
    out = tmp_path_factory.mktemp("robotarium")
    env = {**os.environ, "MPLBACKEND": "Agg"}
    proc = subprocess.run([sys.executable, str(bundle.path / "main.py"), "--no-figure",
                           "--iterations", str(ITERATIONS), "--out-dir", str(out)],
                          cwd=out, env=env, capture_output=True, text=True, timeout=300)
    return proc, out


def test_main_imports_only_what_the_robotarium_has(bundle):
    tree = ast.parse((bundle.path / "main.py").read_text())
    imported = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            imported |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            imported.add(node.module.split(".")[0])
    assert imported <= ALLOWED_IMPORTS, imported - ALLOWED_IMPORTS


def test_paths_are_in_the_robotarium_frame_and_slow_enough(bundle):
    config = bundle.json("robotarium.json")
    times = bundle.array("time.npy")
    hiders = bundle.array("hiders.npy")
    seekers = [bundle.array(f"seekers_{s}.npy") for s in ("repaired", "nominal")]
    assert hiders.shape == (bundle.manifest["scenarios"], len(times), 5, 2)
    fastest = max(max_speed(times, hiders), *(max_speed(times, s) for s in seekers))
    assert fastest <= REFERENCE_SPEED_LIMIT + 1e-9 < MAX_LINEAR_VELOCITY
    assert fastest == pytest.approx(config["speed"]["max_waypoint_speed_mps"])
    everything = np.concatenate([hiders.reshape(-1, 2)] + [s.reshape(-1, 2) for s in seekers])
    assert np.all(everything[:, 0] > BOUNDARY[0]) and np.all(everything[:, 0] < BOUNDARY[1])
    assert np.all(everything[:, 1] > BOUNDARY[2]) and np.all(everything[:, 1] < BOUNDARY[3])
    # the task's paths, scaled into the testbed
    scale = config["frame"]["scale"]
    task_paths = bundle.failures["arrays"]["repaired.hider_positions"]
    np.testing.assert_allclose(hiders, scale * task_paths, atol=1e-5)
    assert config["default_scenario"] == int(np.argmax(bundle.failures["arrays"]["repaired.cost"]))


def test_main_runs_in_the_robotarium_simulator(simulator_run, bundle):
    proc, out = simulator_run
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "No errors in your simulation" in proc.stdout, proc.stdout
    for word in ("boundaries", "collided", "actuator"):
        assert word not in proc.stdout
    scenario = bundle.json("robotarium.json")["default_scenario"]
    poses = np.load(out / f"poses_repaired_scenario{scenario}.npy", allow_pickle=False)
    assert poses.shape == (ITERATIONS + 1, 3, 8) and np.all(np.isfinite(poses))
    text = np.loadtxt(out / f"poses_repaired_scenario{scenario}.txt", delimiter=",", skiprows=1)
    assert text.shape == (ITERATIONS + 1, 1 + 3 * 8)
    assert not (out / "main.py").exists()  # it ran from the bundle, files found next to it


def test_analysis_of_the_simulator_poses(simulator_run, bundle, tmp_path, capsys):
    _, out = simulator_run
    scenario = bundle.json("robotarium.json")["default_scenario"]
    poses = out / f"poses_repaired_scenario{scenario}.npy"
    result = analyze(bundle.path, poses)
    assert (result["seekers"], result["scenario"], result["complete"]) == ("repaired", scenario, False)
    for part in ("measured", "measured_vs_measured_hiders", "predicted"):
        assert np.isfinite(result[part]["cost"]) and 0 <= result[part]["escaped"] <= 5
        assert len(result[part]["hider_min_distance_m"]) == 5
    assert result["tracking_error_m"]["mean"] < 0.2
    assert analyze_main([str(bundle.path), str(poses), "--json", str(tmp_path / "a.json")]) == 0
    printed = capsys.readouterr().out
    assert "predicted (simulation)" in printed and "measured seekers vs planned hiders" in printed
    assert json.loads((tmp_path / "a.json").read_text())["scenario"] == scenario


def test_analysis_of_perfect_tracking_reproduces_the_prediction(bundle, tmp_path):
    """Poses exactly on the planned paths give the simulation's cost: frames and times line up."""
    config = bundle.json("robotarium.json")
    for seekers in ("repaired", "nominal"):
        k = 1 % config["scenarios"]
        times, dt = bundle.array("time.npy"), config["time"]["robotarium_time_step_s"]
        paths = np.concatenate([bundle.array(f"seekers_{seekers}.npy"),
                                bundle.array("hiders.npy")[k]], axis=1)
        t = np.arange(int(np.ceil(times[-1] / dt)) + 1) * dt
        xy = np.stack([np.interp(t, times, paths[:, r, c]) for r in range(8) for c in range(2)], -1)
        poses = np.zeros((len(t), 3, 8))
        poses[:, :2, :] = xy.reshape(len(t), 8, 2).transpose(0, 2, 1)
        path = tmp_path / f"poses_{seekers}_scenario{k}.npy"
        np.save(path, poses)
        result = analyze(bundle.path, path)
        assert result["complete"]
        assert result["measured"]["cost"] == pytest.approx(result["predicted"]["cost"], abs=1e-3)
        assert result["measured"]["escaped"] == result["predicted_bundle"]["escaped"]
        assert result["predicted"]["cost"] == pytest.approx(result["predicted_bundle"]["cost"], abs=1e-4)


def test_main_with_the_current_robotarium_api(bundle, tmp_path, monkeypatch):
    """Keyword-only constructor, debug() instead of call_at_scripts_end(), renamed barriers."""
    import rps.utilities.barrier_certificates as old_barriers

    calls = []

    class CurrentRobotarium(rps.Robotarium):
        def __init__(self, **kwargs):  # keyword arguments only
            calls.append(sorted(kwargs))
            super().__init__(**kwargs)

        def debug(self):
            calls.append("debug")

        def call_at_scripts_end(self):
            raise AssertionError("the current API has no call_at_scripts_end")

    def create_uni_barrier_certificate_with_boundary(**kwargs):
        calls.append("uni_barrier")
        return old_barriers.create_unicycle_barrier_certificate_with_boundary(**kwargs)

    spec = importlib.util.spec_from_file_location("robotarium_main", bundle.path / "main.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    monkeypatch.setattr(module, "robotarium", types.SimpleNamespace(Robotarium=CurrentRobotarium))
    monkeypatch.setattr(module, "barrier_certificates", types.SimpleNamespace(
        create_uni_barrier_certificate_with_boundary=create_uni_barrier_certificate_with_boundary))
    assert module.main(["--no-figure", "--iterations", "5", "--seekers", "nominal",
                        "--scenario", "0", "--out-dir", str(tmp_path)]) == 0
    assert calls[0] == ["initial_conditions", "number_of_robots", "show_figure", "sim_in_real_time"]
    assert "uni_barrier" in calls and calls[-1] == "debug"
    assert np.load(tmp_path / "poses_nominal_scenario0.npy").shape == (6, 3, 8)
