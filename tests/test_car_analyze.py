"""`make car-analyze`: logged car runs scored with the bundle's outcome rule against the prediction.

Synthetic logs are made from the bundle's own simulated trajectories (ego from the Parquet
arrays, other cars from other_cars.csv) with small noise (tests/car_runs.py, shared with the bag
tests in tests/test_car_rosbag.py); the tiny highway_car run's bundle is shared with
tests/test_car_bundle.py (bundle_helpers.tiny_car_bundle).
"""

import json

import pytest

from bundle_helpers import tiny_car_bundle
from car_runs import crash_into_car0, simulated_runs, write_log
from hardware_export import load_bundle
from hardware_export.bundle import POLICIES
from hardware_export.car_analyze import analyze, main, predictions
from hardware_export.car_log import pose_columns

COST_ATOL = 0.05           # J: 1 mm / 1 mrad of pose noise moves the cost far less than this


@pytest.fixture(scope="module")
def car_bundle():
    return load_bundle(tiny_car_bundle()[1])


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


def test_a_crash_in_the_log_is_exactly_one_more_failure(car_bundle, tmp_path, capsys):
    runs = simulated_runs(car_bundle)
    base = analyze(car_bundle.path, [write_log(tmp_path / "base.csv", runs, noise=1e-3)])
    level = car_bundle.manifest["failure_level"]
    safe = [o for o in base["runs"] if o["kind"] == "prior_sample" and o["policy"] == "nominal"
            and o["predicted_cost"] < level - COST_ATOL and not o["failure"]]
    assert safe
    victim = (safe[0]["scenario"], "nominal")
    rule = car_bundle.json("outcome_rule.json")
    runs[victim] = crash_into_car0(*runs[victim], rule["car_length_m"])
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
