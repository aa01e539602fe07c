"""Synthetic logged runs of the 1/10-scale car, made from a car bundle's own simulation: the
runs, a forced crash, and the logs car-analyze reads (a CSV, or one rosbag2 per run).

Shared by tests/test_car_analyze.py (CSV) and tests/test_car_rosbag.py (bags), so that both
readers are checked on the same runs.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

from hardware_export.bundle import POLICIES
from hardware_export.car_log import pose_columns

T0_NS = 1_700_000_000 * 10**9   # a bag's clock at the policy's first action (any epoch works)
LATENCY_NS = 3_000_000          # bag receive time after a message's header stamp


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


def noisy(runs, noise: float, seed: int = 0):
    """`runs` with Gaussian noise (m on x, y; rad on yaw) on every pose, as write_log adds it."""
    rng = np.random.default_rng(seed)
    out = {}
    for key, (t, ego, others) in runs.items():
        poses = np.concatenate([ego[:, None], others], axis=1)
        poses = poses + noise * rng.standard_normal(poses.shape)
        out[key] = (t, poses[:, 0], poses[:, 1:])
    return out


def write_log(path, runs, noise=0.0, seed=0):
    """A car-analyze CSV log of `runs` with Gaussian noise (m on x, y; rad on yaw) on every pose."""
    n_cars = next(iter(runs.values()))[2].shape[1]
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["scenario", "policy", "t"] + pose_columns(n_cars))
        for (s, policy), (t, ego, others) in noisy(runs, noise, seed).items():
            poses = np.concatenate([ego[:, None], others], axis=1)
            for k in range(len(t)):
                w.writerow([s, policy, f"{t[k]:.4f}", *(f"{v:.6f}" for v in poses[k].ravel())])
    return path


def crash_into_car0(t, ego, others, length):
    """The run with the ego driven into car 0 at the step where that is the smallest jump: its
    front-right corner on car 0's centre line, inside car 0, from then on."""
    target = others[:, 0].copy()
    target[:, 0] -= 0.5 * length - 0.015
    target[:, 1] += 0.14
    k = 1 + int(np.argmin(np.abs(ego[1:40, 0] - target[1:40, 0])))
    crashed = ego.copy()
    crashed[k:] = target[k:]
    return t, crashed, others


def track_to_odom(start, pose):
    """The inverse of car_node.odom_to_track: a track-frame (x, y, yaw) as odometry reset at the
    start state, what the car's /odom says."""
    x0, y0, yaw0 = (float(v) for v in start[:3])
    c, s = math.cos(yaw0), math.sin(yaw0)
    dx, dy = pose[0] - x0, pose[1] - y0
    return c * dx + s * dy, -s * dx + c * dy, pose[2] - yaw0


def write_bag(path, run, start, storage="mcap", topics=None, ego_start_s=-0.3, ego_shift=None):
    """A rosbag2 of one run as the car records it: the ego's nav_msgs/Odometry (odom frame, from
    ego_start_s, standing before the first command), car 0's PoseStamped (track frame, at twice
    the rate: midpoints on the linear interpolant, so the scored run is unchanged), car 1's Pose2D
    (no header: bag time) and the policy's AckermannDriveStamped commands at t = 0 .. T - 1
    steps. ego_shift = (i, s): the ego's message i stamped s later, to break its order."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    from hardware_export.car_rosbag import default_topics, typestore

    t, ego, others = run
    topics = topics or default_topics(others.shape[1])
    store = typestore()
    plugin = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}[storage]
    messages = _ego_messages(store, t, ego, start, ego_start_s, ego_shift)
    messages += _car_messages(store, t, others)
    messages += [(int(round(tk * 1e9)), "drive", _drive(store, tk)) for tk in t[:-1]]
    with Writer(Path(path), version=9, storage_plugin=plugin) as writer:
        names = sorted({name for _, name, _ in messages})
        conns = {name: writer.add_connection(topics[name], _type_of(name, messages), typestore=store)
                 for name in names}
        for offset, name, (msg, has_header) in sorted(messages, key=lambda m: (m[0], m[1])):
            stamp = T0_NS + offset + (LATENCY_NS if has_header else 0)
            writer.write(conns[name], stamp, store.serialize_cdr(msg, msg.__msgtype__))
    return Path(path)


def _type_of(name, messages):
    return next(msg.__msgtype__ for _, n, (msg, _) in messages if n == name)


def _stamp(store, offset_s):
    ns = T0_NS + int(round(offset_s * 1e9))
    return store.types["std_msgs/msg/Header"](
        store.types["builtin_interfaces/msg/Time"](ns // 10**9, ns % 10**9), "")


def _pose(store, x, y, yaw):
    g = store.types
    return g["geometry_msgs/msg/Pose"](g["geometry_msgs/msg/Point"](float(x), float(y), 0.0),
                                       g["geometry_msgs/msg/Quaternion"](
                                           0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)))


def _ego_messages(store, t, ego, start, start_s, shift):
    g = store.types
    times = np.concatenate([np.arange(start_s, -1e-9, 0.1), t])
    poses = np.concatenate([np.repeat(ego[:1], len(times) - len(t), axis=0), ego])
    keep = times >= start_s - 1e-9
    times, poses = times[keep], poses[keep]
    stamped = times.copy()
    if shift is not None:
        stamped[shift[0]] += shift[1]          # the header only: the bag keeps its order
    out = []
    for tk, tk_stamp, pose in zip(times, stamped, poses):
        header = _stamp(store, tk_stamp)
        header.frame_id = "odom"
        covariance = np.zeros(36)
        msg = g["nav_msgs/msg/Odometry"](
            header, "base_link", g["geometry_msgs/msg/PoseWithCovariance"](
                _pose(store, *track_to_odom(start, pose)), covariance),
            g["geometry_msgs/msg/TwistWithCovariance"](g["geometry_msgs/msg/Twist"](
                g["geometry_msgs/msg/Vector3"](0.0, 0.0, 0.0),
                g["geometry_msgs/msg/Vector3"](0.0, 0.0, 0.0)), covariance.copy()))
        out.append((int(round(tk * 1e9)), "ego", (msg, True)))
    return out


def _car_messages(store, t, others):
    g = store.types
    out = []
    fine = np.linspace(t[0], t[-1], 2 * len(t) - 1)
    for k, tk in enumerate(fine):
        pose = [np.interp(tk, t, others[:, 0, j]) for j in range(3)]
        header = _stamp(store, tk)
        header.frame_id = "track"
        out.append((int(round(tk * 1e9)), "car0",
                    (g["geometry_msgs/msg/PoseStamped"](header, _pose(store, *pose)), True)))
    for tk, (x, y, yaw) in zip(t, others[:, 1]):
        out.append((int(round(tk * 1e9)), "car1",
                    (g["geometry_msgs/msg/Pose2D"](float(x), float(y), float(yaw)), False)))
    return out


def _drive(store, tk):
    g = store.types
    return (g["ackermann_msgs/msg/AckermannDriveStamped"](
        _stamp(store, tk), g["ackermann_msgs/msg/AckermannDrive"](0.0, 0.0, 1.0, 0.0, 0.0)), True)
