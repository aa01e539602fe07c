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
import re
import subprocess
import sys
import types

import numpy as np
import pytest
from bundle_helpers import TINY_SEARCH_PRIOR, tiny_search_bundle

from hardware_export import load_bundle
from hardware_export.robotarium import (BOUNDARY, MAX_LINEAR_VELOCITY, REFERENCE_SPEED_LIMIT,
                                        max_speed)
from hardware_export.robotarium_analyze import analyze, summarize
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
    n_fail, n_prior = bundle.manifest["scenarios"], bundle.manifest["prior_scenarios"]
    assert (n_prior, config["scenarios"]) == (TINY_SEARCH_PRIOR, n_fail + n_prior)
    assert hiders.shape == (n_fail + n_prior, len(times), 5, 2)
    fastest = max(max_speed(times, hiders), *(max_speed(times, s) for s in seekers))
    assert fastest <= REFERENCE_SPEED_LIMIT + 1e-9 < MAX_LINEAR_VELOCITY
    assert fastest == pytest.approx(config["speed"]["max_waypoint_speed_mps"])
    everything = np.concatenate([hiders.reshape(-1, 2)] + [s.reshape(-1, 2) for s in seekers])
    assert np.all(everything[:, 0] > BOUNDARY[0]) and np.all(everything[:, 0] < BOUNDARY[1])
    assert np.all(everything[:, 1] > BOUNDARY[2]) and np.all(everything[:, 1] < BOUNDARY[3])
    # the task's paths, scaled into the testbed
    scale = config["frame"]["scale"]
    task_paths = np.concatenate([bundle.failures["arrays"]["repaired.hider_positions"],
                                 bundle.prior["arrays"]["repaired.hider_positions"]])
    np.testing.assert_allclose(hiders, scale * task_paths, atol=1e-5)
    for s in ("repaired", "nominal"):  # one seekers file serves every scenario of both kinds
        for rows in (bundle.failures, bundle.prior):
            task_seekers = rows["arrays"][f"{s}.seeker_positions"]
            np.testing.assert_allclose(np.broadcast_to(bundle.array(f"seekers_{s}.npy"),
                                                       task_seekers.shape),
                                       scale * task_seekers, atol=1e-5)
    assert config["default_scenario"] == int(np.argmax(bundle.failures["arrays"]["repaired.cost"]))


def test_every_scenario_is_labelled_with_both_seeker_choices_predictions(bundle):
    """Scenario ids: the predicted failures, then the prior sample, each with its kind, index
    and both seeker choices' predicted cost and escapes, in robotarium.json and README.md."""
    config = bundle.json("robotarium.json")
    n_fail, n_prior = bundle.manifest["scenarios"], bundle.manifest["prior_scenarios"]
    assert config["scenario_labels"] == (
        [{"scenario": i, "kind": "predicted_failure", "index": i} for i in range(n_fail)]
        + [{"scenario": n_fail + i, "kind": "prior_sample", "index": i} for i in range(n_prior)])
    assert (config["predicted_failures"], config["prior_scenarios"]) == (n_fail, n_prior)
    readme = (bundle.path / "README.md").read_text()
    for seekers in ("repaired", "nominal"):
        for key in ("cost", "escaped"):
            expected = np.concatenate([bundle.failures["arrays"][f"{seekers}.{key}"],
                                       bundle.prior["arrays"][f"{seekers}.{key}"]])
            np.testing.assert_allclose(config["predicted"][seekers][key], expected, atol=1e-6)
        assert len(config["start"]["lead_in_iterations"][seekers]) == n_fail + n_prior
    for label in config["scenario_labels"]:
        k = label["scenario"]
        row = (f"| {k} | {label['kind']} | {label['index']} | "
               f"{config['predicted']['repaired']['cost'][k]:.3f} | "
               f"{config['predicted']['repaired']['escaped'][k]} | "
               f"{config['predicted']['nominal']['cost'][k]:.3f} | ")
        assert row in readme, row
    assert f"ids {n_fail} to {n_fail + n_prior - 1} the fixed test set of {n_prior}" in readme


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
    # the lead-in ends where the game's poses begin, near the paths' starts
    config = bundle.json("robotarium.json")
    lead_in = np.load(out / f"leadin_repaired_scenario{scenario}.npy", allow_pickle=False)
    assert lead_in.shape == (config["start"]["lead_in_iterations"]["repaired"][scenario] + 1, 3, 8)
    np.testing.assert_array_equal(lead_in[-1], poses[0])
    initial = bundle.array("initial_poses.npy")[0, scenario]
    np.testing.assert_allclose(lead_in[0], initial, atol=1e-9)
    path_starts = np.concatenate([bundle.array("seekers_repaired.npy")[0],
                                  bundle.array("hiders.npy")[scenario, 0]])
    assert np.linalg.norm(poses[0, :2].T - path_starts, axis=1).mean() < 0.1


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
    assert result["kind"] == "predicted_failure" and result["index"] == scenario
    assert analyze_main([str(bundle.path), str(poses), "--json", str(tmp_path / "a.json")]) == 0
    printed = capsys.readouterr().out
    assert "predicted (simulation)" in printed and "measured seekers vs planned hiders" in printed
    assert f"scenario {scenario} (predicted_failure {scenario})" in printed
    # a run stopped early is named and kept out of the failure rates
    assert f"left out of the rates (the run stopped early): {poses}" in printed
    written = json.loads((tmp_path / "a.json").read_text())
    assert written["runs"][0]["scenario"] == scenario and written["rates"] == []


def perfect_poses(bundle, seekers, k, folder):
    """A poses file of a run exactly on the planned paths of seekers choice and scenario id k."""
    config = bundle.json("robotarium.json")
    times, dt = bundle.array("time.npy"), config["time"]["robotarium_time_step_s"]
    paths = np.concatenate([bundle.array(f"seekers_{seekers}.npy"),
                            bundle.array("hiders.npy")[k]], axis=1)
    t = np.arange(int(np.ceil(times[-1] / dt)) + 1) * dt
    xy = np.stack([np.interp(t, times, paths[:, r, c]) for r in range(8) for c in range(2)], -1)
    poses = np.zeros((len(t), 3, 8))
    poses[:, :2, :] = xy.reshape(len(t), 8, 2).transpose(0, 2, 1)
    path = folder / f"poses_{seekers}_scenario{k}.npy"
    np.save(path, poses)
    return path


@pytest.mark.parametrize("kind", ["predicted_failure", "prior_sample"])
def test_analysis_of_perfect_tracking_reproduces_the_prediction(bundle, tmp_path, kind):
    """Poses exactly on the planned paths give the simulation's cost: frames and times line up,
    for a predicted failure and a prior-sample scenario."""
    n_fail = bundle.manifest["scenarios"]
    index = 1 % n_fail if kind == "predicted_failure" else TINY_SEARCH_PRIOR - 1
    k = index if kind == "predicted_failure" else n_fail + index
    for seekers in ("repaired", "nominal"):
        result = analyze(bundle.path, perfect_poses(bundle, seekers, k, tmp_path))
        assert result["complete"] and (result["kind"], result["index"]) == (kind, index)
        assert result["measured"]["cost"] == pytest.approx(result["predicted"]["cost"], abs=1e-3)
        assert result["measured"]["escaped"] == result["predicted_bundle"]["escaped"]
        assert result["predicted"]["cost"] == pytest.approx(result["predicted_bundle"]["cost"], abs=1e-4)


def test_summary_of_several_runs_counts_hardware_failures_per_kind_and_seekers(bundle, tmp_path,
                                                                              capsys):
    """Both seeker choices on a predicted failure and on a prior scenario, one run with its
    seekers parked in a corner (hiders escape): the hardware rate counts J > J* of each run
    with a Clopper-Pearson interval, the predicted rate the bundle's prediction of the same runs."""
    from scipy.stats import beta

    config = bundle.json("robotarium.json")
    level = bundle.manifest["failure_level"]
    n_fail = config["predicted_failures"]
    paths = []
    for seekers in ("repaired", "nominal"):
        for k in (0, n_fail, n_fail + 1):
            (tmp_path / f"run_{seekers}_{k}").mkdir()
            paths.append(perfect_poses(bundle, seekers, k, tmp_path / f"run_{seekers}_{k}"))
    parked = np.load(paths[-1])
    parked[:, :2, :3] = np.array([[-1.3], [-0.8]])   # the nominal seekers never leave a corner
    np.save(paths[-1], parked)
    summary = summarize(bundle.path, paths)
    assert summary["runs"][-1]["measured_vs_measured_hiders"]["escaped"] >= 1
    assert summary["runs"][-1]["measured_vs_measured_hiders"]["cost"] > level
    assert not summary["left_out"]
    rates = {(r["kind"], r["seekers"]): r for r in summary["rates"]}
    assert sorted(rates) == sorted((k, s) for k in ("predicted_failure", "prior_sample")
                                   for s in ("repaired", "nominal"))
    for (kind, seekers), r in rates.items():
        ids = [0] if kind == "predicted_failure" else [n_fail, n_fail + 1]
        runs = [o for o in summary["runs"] if (o["kind"], o["seekers"]) == (kind, seekers)]
        assert [o["scenario"] for o in runs] == ids
        hw = sum(o["measured_vs_measured_hiders"]["cost"] > level for o in runs)
        predicted = sum(config["predicted"][seekers]["cost"][k] > level for k in ids)
        assert (r["hardware"]["failures"], r["hardware"]["runs"]) == (hw, len(ids))
        assert (r["predicted"]["failures"], r["predicted"]["runs"]) == (predicted, len(ids))
        low = beta.ppf(0.025, hw, len(ids) - hw + 1) if hw else 0.0
        high = beta.ppf(0.975, hw + 1, len(ids) - hw) if hw < len(ids) else 1.0
        np.testing.assert_allclose(r["hardware"]["ci"], [low, high], atol=1e-4)
    assert rates[("prior_sample", "nominal")]["hardware"]["failures"] >= 1  # the parked run
    assert analyze_main([str(bundle.path)] + [str(p) for p in paths]) == 0
    printed = capsys.readouterr().out
    assert "Clopper-Pearson" in printed and "prior_sample      nominal" in printed
    assert analyze_main([str(bundle.path), str(paths[0]), str(paths[1]), "--seekers", "nominal"]) == 2
    assert "error: --seekers / --scenario name one run, but 2 poses files" in capsys.readouterr().err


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


def test_main_runs_a_prior_sample_scenario(bundle, tmp_path, capsys):
    """The last scenario id is the prior sample's last: main.py runs it and says which it is."""
    spec = importlib.util.spec_from_file_location("robotarium_main", bundle.path / "main.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    last = bundle.json("robotarium.json")["scenarios"] - 1
    assert module.main(["--no-figure", "--iterations", "5", "--scenario", str(last),
                        "--out-dir", str(tmp_path)]) == 0
    assert f"scenario {last} (prior_sample {TINY_SEARCH_PRIOR - 1})" in capsys.readouterr().out
    assert np.load(tmp_path / f"poses_repaired_scenario{last}.npy").shape == (6, 3, 8)


@pytest.mark.parametrize("argv, message", [
    (["--seekers", "greedy"], "error: --seekers must be one of ['repaired', 'nominal']"),
    (["--scenario", "99"], "error: --scenario must be in 0.."),
])
def test_main_names_the_bad_argument(bundle, argv, message):
    spec = importlib.util.spec_from_file_location("robotarium_main", bundle.path / "main.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    with pytest.raises(SystemExit, match=re.escape(message)):
        module.main(argv + ["--no-figure"])
