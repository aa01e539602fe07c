"""`make car-analyze`: logged car runs scored with the bundle's outcome rule against the prediction.

Synthetic logs are made from the bundle's own simulated trajectories (ego from the Parquet
arrays, other cars from other_cars.csv) with small noise; the tiny highway_car run's bundle is
shared with tests/test_car_bundle.py (bundle_helpers.tiny_car_bundle).
"""

import csv
import json

import numpy as np
import pytest

from bundle_helpers import tiny_car_bundle
from hardware_export import load_bundle
from hardware_export.bundle import POLICIES
from hardware_export.car_analyze import analyze, main, predictions
from hardware_export.car_log import pose_columns

COST_ATOL = 0.05           # J: 1 mm / 1 mrad of pose noise moves the cost far less than this


@pytest.fixture(scope="module")
def car_bundle():
    return load_bundle(tiny_car_bundle()[1])


def simulated_runs(bundle):
    """(scenario, policy) -> (times (T + 1,), ego (T + 1, 3), others (T + 1, n, 3)) of the
    bundle's simulation: the ego's start, its recorded states, and the other cars' trajectories."""
    arrays = {**{f"f.{k}": v for k, v in bundle.failures["arrays"].items()},
              **{f"p.{k}": v for k, v in bundle.prior["arrays"].items()}}
    with open(bundle.files["other_cars.csv"]) as fh:
        rows = list(csv.DictReader(fh))
    n_cars = 1 + max(int(r["car"]) for r in rows)
    others = {}
    for r in rows:
        others.setdefault(int(r["scenario"]), [[] for _ in range(n_cars)])[int(r["car"])].append(
            [float(r[k]) for k in ("x_m", "y_m", "yaw_rad")])
    ego0 = np.asarray(bundle.json("policy.json")["start_state"]["ego_init"][:3])
    n_fail = bundle.failures["phi"].shape[0]
    runs = {}
    for policy in POLICIES:
        egos = np.concatenate([arrays[f"f.{policy}.ego"], arrays[f"p.{policy}.ego"]])
        for s in range(egos.shape[0]):
            ego = np.concatenate([ego0[None], egos[s, :, :3]])
            steps = ego.shape[0]
            runs[s, policy] = (0.1 * np.arange(steps), ego,
                               np.asarray(others[s], float).transpose(1, 0, 2))
    assert len(runs) == 2 * (n_fail + bundle.prior["phi"].shape[0])
    return runs


def write_log(path, runs, noise=0.0, seed=0):
    """A car-analyze log of `runs` with Gaussian noise (m on x, y; rad on yaw) on every pose."""
    rng = np.random.default_rng(seed)
    n_cars = next(iter(runs.values()))[2].shape[1]
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["scenario", "policy", "t"] + pose_columns(n_cars))
        for (s, policy), (t, ego, others) in runs.items():
            poses = np.concatenate([ego[:, None], others], axis=1)
            poses = poses + noise * rng.standard_normal(poses.shape)
            for k in range(len(t)):
                w.writerow([s, policy, f"{t[k]:.4f}", *(f"{v:.6f}" for v in poses[k].ravel())])
    return path


def test_a_log_of_the_simulation_reproduces_the_predicted_outcomes(car_bundle, tmp_path):
    runs = simulated_runs(car_bundle)
    predicted = predictions(car_bundle)
    level = car_bundle.manifest["failure_level"]
    exact = analyze(car_bundle.path, [write_log(tmp_path / "exact.csv", runs)])
    for o in exact["runs"]:
        assert o["cost"] == pytest.approx(o["predicted_cost"], abs=1e-3), o
        assert o["failure"] == o["predicted_failure"] and o["collided"] == o["predicted_collided"]
    noisy_log = write_log(tmp_path / "noisy.csv", runs, noise=1e-3, seed=1)
    noisy = analyze(car_bundle.path, [noisy_log])
    assert len(noisy["runs"]) == len(runs)
    clear = 0
    for o in noisy["runs"]:
        assert o["kind"] == predicted[o["policy"]]["kind"][o["scenario"]]
        assert abs(o["cost"] - o["predicted_cost"]) < COST_ATOL, o
        if abs(o["predicted_cost"] - level) > COST_ATOL:
            clear += 1
            assert o["failure"] == o["predicted_failure"], o
    assert clear >= 0.8 * len(runs)
    assert any(o["predicted_failure"] for o in noisy["runs"])  # the sample has a failure to find
    for r in noisy["rates"]:
        assert r["hardware"]["failures"] == r["predicted"]["failures"]
        assert 0.0 <= r["hardware"]["ci"][0] <= r["hardware"]["rate"] <= r["hardware"]["ci"][1] <= 1.0
    assert {(r["kind"], r["policy"]) for r in noisy["rates"]} == {
        (k, p) for k in ("predicted_failure", "prior_sample") for p in POLICIES}


def _crash_into_car0(t, ego, others, length):
    """The run with the ego driven into car 0 at the step where that is the smallest jump: its
    front-right corner on car 0's centre line, inside car 0, from then on."""
    target = others[:, 0].copy()
    target[:, 0] -= 0.5 * length - 0.015
    target[:, 1] += 0.14
    k = 1 + int(np.argmin(np.abs(ego[1:40, 0] - target[1:40, 0])))
    crashed = ego.copy()
    crashed[k:] = target[k:]
    return t, crashed, others


def test_a_crash_in_the_log_is_exactly_one_more_failure(car_bundle, tmp_path, capsys):
    runs = simulated_runs(car_bundle)
    base = analyze(car_bundle.path, [write_log(tmp_path / "base.csv", runs, noise=1e-3)])
    level = car_bundle.manifest["failure_level"]
    safe = [o for o in base["runs"] if o["kind"] == "prior_sample" and o["policy"] == "nominal"
            and o["predicted_cost"] < level - COST_ATOL and not o["failure"]]
    assert safe
    victim = (safe[0]["scenario"], "nominal")
    rule = car_bundle.json("outcome_rule.json")
    runs[victim] = _crash_into_car0(*runs[victim], rule["car_length_m"])
    log = write_log(tmp_path / "crash.csv", runs, noise=1e-3)
    out = tmp_path / "result.json"
    assert main([str(car_bundle.path), str(log), "--json", str(out)]) == 0
    crashed = json.loads(out.read_text())
    hit = [o for o in crashed["runs"] if (o["scenario"], o["policy"]) == victim]
    assert len(hit) == 1 and hit[0]["failure"] and hit[0]["collided"]
    assert hit[0]["cost"] > level and not hit[0]["predicted_failure"]
    others = {(o["scenario"], o["policy"]): o["failure"] for o in base["runs"]}
    for o in crashed["runs"]:
        if (o["scenario"], o["policy"]) != victim:
            assert o["failure"] == others[o["scenario"], o["policy"]]
    count = lambda res, kind, policy: next(r["hardware"]["failures"] for r in res["rates"]  # noqa: E731
                                          if (r["kind"], r["policy"]) == (kind, policy))
    for kind in ("predicted_failure", "prior_sample"):
        for policy in POLICIES:
            more = int((kind, policy) == ("prior_sample", "nominal"))
            assert count(crashed, kind, policy) == count(base, kind, policy) + more
    printed = capsys.readouterr().out
    assert "prior_sample" in printed and "Clopper-Pearson" in printed


def _lines(path):
    return path.read_text().splitlines()


@pytest.mark.parametrize("damage, line, message", [
    ("missing column", 1, r"missing column\(s\) car1_yaw"),
    ("not a number", 5, r"column ego_y: 'abc' is not a number"),
    ("truncated row", "last", r"fields, the header has 12 \(truncated row"),
    ("time goes back", 7, r"t = 0.1 s does not increase within scenario 0 policy repaired"),
    ("unknown scenario", 3, r"column scenario: 999 is not in this bundle"),
    ("ends early", "end of run 0", r"the log ends at t = 1 s, before the run is done"),
])
def test_a_malformed_log_is_named_by_file_and_line(car_bundle, tmp_path, capsys, damage, line,
                                                   message):
    runs = simulated_runs(car_bundle)
    log = write_log(tmp_path / "log.csv", runs)
    lines = _lines(log)
    if damage == "missing column":
        header = lines[0].split(",")
        cut = header.index("car1_yaw")
        lines = [",".join(f for i, f in enumerate(row.split(",")) if i != cut) for row in lines]
    elif damage == "not a number":
        fields = lines[4].split(",")
        fields[4] = "abc"
        lines[4] = ",".join(fields)
    elif damage == "truncated row":
        lines[-1] = lines[-1][: len(lines[-1]) // 2]
        line = len(lines)
    elif damage == "time goes back":
        fields = lines[6].split(",")
        fields[2] = "0.1"
        lines[6] = ",".join(fields)
    elif damage == "unknown scenario":
        lines[2] = "999" + lines[2][lines[2].index(","):]
    elif damage == "ends early":
        steps = len(next(iter(runs.values()))[0])
        keep = [i for i, row in enumerate(lines)
                if not (row.startswith("0,repaired,") and float(row.split(",")[2]) > 1.0 + 1e-9)]
        lines = [lines[i] for i in keep]
        line = 1 + 11                                 # header + samples at t = 0 .. 1.0 s
        assert steps > 11
    log.write_text("\n".join(lines) + "\n")
    out = tmp_path / "result.json"
    assert main([str(car_bundle.path), str(log), "--json", str(out)]) == 2
    err = capsys.readouterr()
    assert err.out == ""
    first = err.err.strip().splitlines()
    assert len(first) == 1 and first[0].startswith(f"error: {log}:{line}: "), first
    assert __import__("re").search(message, first[0]), first[0]
    assert not out.exists()


def test_an_empty_log_is_refused(car_bundle, tmp_path, capsys):
    """A missing file, an empty file and a log with no data rows get the error line, not an
    empty report."""
    missing = tmp_path / "missing.csv"
    assert main([str(car_bundle.path), str(missing)]) == 2
    assert capsys.readouterr().err.startswith(f"error: {missing}: cannot open")
    empty = tmp_path / "empty.csv"
    empty.write_text("")
    assert main([str(car_bundle.path), str(empty)]) == 2
    assert capsys.readouterr().err.startswith(f"error: {empty}:1: empty file")
    header_only = tmp_path / "header.csv"
    header_only.write_text(",".join(["scenario", "policy", "t"] + pose_columns(2)) + "\n")
    assert main([str(car_bundle.path), str(header_only)]) == 2
    assert capsys.readouterr().err.startswith(f"error: {header_only}:2: no data rows")
