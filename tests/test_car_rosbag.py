"""`make car-analyze` on rosbag2 recordings: one bag per run, scored as the CSV log of the same run.

The bags are written with rosbags' own writer from the bundle's simulated runs with noise
(tests/car_runs.py, shared with tests/test_car_analyze.py), as the car records them: the ego's
odometry, the other cars' poses (PoseStamped, Pose2D), the policy's commands.
"""

import json
import re

import numpy as np
import pytest

from bundle_helpers import tiny_car_bundle
from car_runs import LATENCY_NS, crash_into_car0, noisy, simulated_runs, write_bag, write_log
from hardware_export import load_bundle
from hardware_export.bundle import POLICIES
from hardware_export.car_analyze import analyze, main
from hardware_export.car_rosbag import TopicError, default_topics, read_car_bag, topic_map

NOISE = 1e-3               # m, rad on every pose
COST_ATOL = 0.05           # J: as tests/test_car_analyze.py


@pytest.fixture(scope="module")
def car_bundle():
    return load_bundle(tiny_car_bundle()[1])


@pytest.fixture(scope="module")
def start(car_bundle):
    return car_bundle.json("policy.json")["start_state"]["ego_init"]


@pytest.fixture(scope="module")
def runs(car_bundle):
    return noisy(simulated_runs(car_bundle), NOISE, seed=1)


@pytest.fixture(scope="module")
def bags(runs, start, tmp_path_factory):
    """(scenario, policy) -> its bag: .mcap and .db3 folders in turn, the first two given as
    their single storage file."""
    root = tmp_path_factory.mktemp("bags")
    out = {}
    for i, (key, run) in enumerate(runs.items()):
        storage = ("mcap", "sqlite3")[i % 2]
        folder = write_bag(root / f"scenario{key[0]}_{key[1]}_run1", run, start, storage)
        out[key] = folder / f"{folder.name}.{('mcap', 'db3')[i % 2]}" if i < 2 else folder
    return out


@pytest.fixture(scope="module")
def scored(car_bundle, bags):
    return analyze(car_bundle.path, list(bags.values()))


def _by_run(result):
    return {(o["scenario"], o["policy"]): o for o in result["runs"]}


def _counts(result):
    return {(r["kind"], r["policy"]): (r["hardware"]["failures"], r["hardware"]["runs"])
            for r in result["rates"]}


def test_bags_score_as_the_csv_log_of_the_same_runs(car_bundle, runs, scored, tmp_path):
    from_csv = analyze(car_bundle.path, [write_log(tmp_path / "runs.csv", runs)])
    csv_runs, bag_runs = _by_run(from_csv), _by_run(scored)
    assert csv_runs.keys() == bag_runs.keys() == runs.keys()
    for key, o in bag_runs.items():
        assert o["cost"] == pytest.approx(csv_runs[key]["cost"], abs=1e-4), o
        assert (o["failure"], o["collided"]) == (csv_runs[key]["failure"], csv_runs[key]["collided"])
        assert o["lines"] == [None, None]
    assert _counts(scored) == _counts(from_csv)
    assert any(o["failure"] for o in bag_runs.values())  # the sample has a failure to find
    assert scored["topics"] == default_topics(2) and from_csv["topics"] is None


def test_a_crash_in_one_bag_is_exactly_one_more_failure(car_bundle, runs, bags, scored, start,
                                                        tmp_path, capsys):
    level = car_bundle.manifest["failure_level"]
    safe = [o for o in scored["runs"] if o["kind"] == "prior_sample" and o["policy"] == "nominal"
            and o["predicted_cost"] < level - COST_ATOL and not o["failure"]]
    assert safe
    victim = (safe[0]["scenario"], "nominal")
    length = car_bundle.json("outcome_rule.json")["car_length_m"]
    crashed = write_bag(tmp_path / f"scenario{victim[0]}_nominal_crash",
                        crash_into_car0(*runs[victim], length), start, "sqlite3")
    logs = [str(crashed if key == victim else bag) for key, bag in bags.items()]
    out = tmp_path / "result.json"
    assert main([str(car_bundle.path), *logs, "--json", str(out)]) == 0
    result = json.loads(out.read_text())
    hit = _by_run(result)[victim]
    assert hit["failure"] and hit["collided"] and hit["log"] == str(crashed)
    before = _counts(scored)
    for kind_policy, (failures, n) in _counts(result).items():
        more = int(kind_policy == ("prior_sample", "nominal"))
        assert (failures, n) == (before[kind_policy][0] + more, before[kind_policy][1])
    printed = capsys.readouterr().out
    assert "bag topics: ego=/odom, car0=/car0/pose, car1=/car1/pose, drive=/drive" in printed
    assert "Clopper-Pearson" in printed


def test_a_bag_is_read_by_header_time_in_the_track_frame(tmp_path):
    """Renamed topics; header stamps (not the bag's receive times, LATENCY_NS later) give t;
    the ego's odometry is mapped from the start state; car 0's twice-rate poses add times."""
    start = (-4.0, -0.5, 0.3, 0.5)
    t = 0.1 * np.arange(5)
    ego = np.stack([-4.0 + 0.5 * t, -0.5 + 0.1 * t, 0.3 + 0.2 * t], axis=-1)
    others = np.stack([np.stack([-3.0 + 0.4 * t, 0.5 + 0 * t, 3.1 + 0.2 * t], -1)] * 2, axis=1)
    topics = topic_map(2, ["ego=/vesc/odom", "car0=mocap/car0", "drive=/ackermann_cmd"])
    bag = write_bag(tmp_path / "scenario1_nominal", (t, ego, others), start, "sqlite3", topics)
    [run] = read_car_bag(bag, topics, 3, POLICIES, start)
    assert (run.scenario, run.policy, run.path) == (1, "nominal", str(bag))
    assert LATENCY_NS > 0
    np.testing.assert_allclose(run.t, 0.05 * np.arange(9), atol=1e-9)
    np.testing.assert_allclose(run.ego[::2], ego, atol=1e-9)
    np.testing.assert_allclose(run.others[::2], others, atol=1e-9)  # yaw past pi: unwrapped


def test_the_bundle_readme_says_how_to_record_a_bag(car_bundle):
    readme = (car_bundle.path / "README.md").read_text()
    assert "ros2 bag record -o scenario3_nominal_run1 /odom /car0/pose /car1/pose /drive" in readme
    assert 'TOPICS="ego=/vesc/odom,car0=/mocap/car0/pose"' in readme


def test_topic_mapping_is_checked():
    assert topic_map(2) == {"ego": "/odom", "car0": "/car0/pose", "car1": "/car1/pose",
                            "drive": "/drive"}
    for pairs, message in [(["car2=/x"], r"unknown name 'car2'; the names are ego, car0, car1, "
                                         "drive"),
                           (["ego"], r"expected NAME=TOPIC"),
                           (["car0=/odom"], r"/odom is mapped to both ego and car0")]:
        with pytest.raises(TopicError, match=message):
            topic_map(2, pairs)


def _damaged(kind, runs, start, tmp_path):
    """(log path, --topic pairs, message pattern) of a bag car-analyze must refuse."""
    run = runs[0, "repaired"]
    name = tmp_path / "scenario0_repaired"
    if kind == "missing topic":
        topics = {**default_topics(2), "car1": "/elsewhere"}
        return write_bag(name, run, start, topics=topics), [], (
            r"no topic /car1/pose \(car1\) in the bag; it has /car0/pose, /drive, /elsewhere, "
            r"/odom \(map it: --topic car1=TOPIC, with make TOPICS=car1=TOPIC\)")
    if kind == "not a pose type":
        return write_bag(name, run, start), ["car0=/drive", "drive=/car0/pose"], (
            r"topic /drive \(car0\) is ackermann_msgs/msg/AckermannDriveStamped; a pose topic is "
            r"one of geometry_msgs/msg/PoseStamped, nav_msgs/msg/Odometry, geometry_msgs/msg/Pose2D")
    if kind == "unreadable":
        path = tmp_path / "scenario0_repaired.mcap"
        path.write_bytes(b"not a bag" * 50)
        return path, [], r"cannot read the bag \(File magic is invalid.\)"
    if kind == "truncated":
        bag = write_bag(name, run, start) / "scenario0_repaired.mcap"
        bag.write_bytes(bag.read_bytes()[:5000])
        return bag, [], r"cannot read the bag \("
    if kind == "no metadata":
        name.mkdir()
        return name, [], (r"not a rosbag2 folder \(no metadata.yaml in it; a recording stopped "
                          r"before writing it can be given as its .db3 or .mcap file\)")
    if kind == "unnamed":
        return write_bag(tmp_path / "rosbag2_run", run, start), [], (
            r"the bag's name 'rosbag2_run' does not say its run: name it scenario<id>_<policy>")
    if kind == "time goes back":
        return write_bag(name, run, start, ego_shift=(6, -0.25)), [], (
            r"topic /odom \(ego\): message 7 at t = 0.05 s does not increase \(message 6 at "
            r"t = 0.2 s\)")
    if kind == "starts late":
        return write_bag(name, run, start, ego_start_s=0.2), [], (
            r"topic /odom \(ego\) starts at t = 0.2 s after the first command")
    if kind == "ends early":
        return write_bag(name, tuple(a[:11] for a in run), start), [], (
            r"scenario 0 policy repaired: the log ends at t = 1 s, before the run is done")
    assert kind == "ROS 1"
    path = tmp_path / "scenario0_repaired.bag"
    path.write_bytes(b"#ROSBAG V2.0\n")
    return path, [], r"a ROS 1 bag; car-analyze reads rosbag2 recordings"


@pytest.mark.parametrize("kind", ["missing topic", "not a pose type", "unreadable", "truncated",
                                  "no metadata", "unnamed", "time goes back", "starts late",
                                  "ends early", "ROS 1"])
def test_a_bag_that_cannot_be_scored_is_one_error_line(car_bundle, runs, start, tmp_path,
                                                        capsys, kind):
    log, pairs, message = _damaged(kind, runs, start, tmp_path)
    out = tmp_path / "result.json"
    topic_args = [arg for pair in pairs for arg in ("--topic", pair)]
    assert main([str(car_bundle.path), str(log), *topic_args, "--json", str(out)]) == 2
    err = capsys.readouterr()
    assert err.out == "" and not out.exists()
    lines = err.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"error: {log}: "), lines
    assert re.search(message, lines[0]), lines[0]


def test_a_bad_topic_mapping_is_one_error_line(car_bundle, bags, capsys):
    log = str(next(iter(bags.values())))
    assert main([str(car_bundle.path), log, "--topic", "car7=/x"]) == 2
    err = capsys.readouterr()
    assert err.out == "" and err.err.strip().splitlines() == [
        "error: --topic car7=/x: unknown name 'car7'; the names are ego, car0, car1, drive"]
