"""Logged runs of the 1/10-scale car from rosbag2 recordings: one bag is one run, read into the
LoggedRun that hardware_export.car_log reads from a CSV.

Why: the lab records the car with `ros2 bag record`; car-analyze scores a bag as it scores a CSV
and refuses one it cannot score with LogError naming the bag and what is wrong in it.
"""

from __future__ import annotations

import functools
import re
from pathlib import Path
from typing import Iterable, Mapping

import numpy as np

from hardware_export.car_log import LogError, LoggedRun
from hardware_export.car_node import odom_to_track, quaternion_yaw
from hardware_export.car_score import TIME_TOLERANCE_S

BAG_SUFFIXES = (".db3", ".mcap")
DRIVE = "drive"            # the policy's commands: the first one's time is t = 0 of the run
EGO = "ego"
ODOM_FRAME = "odom"        # an ego pose in this frame is odometry reset at the start state
POSE_TYPES = ("geometry_msgs/msg/PoseStamped", "nav_msgs/msg/Odometry",
              "geometry_msgs/msg/Pose2D")
RUN_NAME = "scenario<id>_<policy>[_<anything>]"
REASON_CHARS = 160         # of rosbags' message on an unreadable bag (it may quote whole types)
# ros2_policy_node.py's output type; not in rosbags' type stores, and bags recorded on ROS 2
# Humble (.db3) carry no message definitions
ACKERMANN_TYPES = {
    "ackermann_msgs/msg/AckermannDrive": "float32 steering_angle\nfloat32 steering_angle_velocity\n"
                                         "float32 speed\nfloat32 acceleration\nfloat32 jerk\n",
    "ackermann_msgs/msg/AckermannDriveStamped": "std_msgs/Header header\nAckermannDrive drive\n",
}


class TopicError(ValueError):
    """A --topic mapping car-analyze cannot use: not NAME=TOPIC, an unknown name, or one topic
    under two names."""


def default_topics(n_cars: int) -> dict[str, str]:
    """name -> topic as the lab records them by default: the ego's odometry and the commands as
    ros2_policy_node.py subscribes and publishes them, other car i's pose on /car<i>/pose."""
    return {EGO: "/odom", **{f"car{i}": f"/car{i}/pose" for i in range(n_cars)}, DRIVE: "/drive"}


def topic_map(n_cars: int, pairs: Iterable[str] = ()) -> dict[str, str]:
    """The default mapping with each "NAME=TOPIC" of `pairs` over it (a topic without its
    leading / gets one); TopicError for what cannot be used."""
    topics = default_topics(n_cars)
    for pair in pairs:
        name, sep, topic = (part.strip() for part in pair.partition("="))
        if not sep or not name or not topic:
            raise TopicError(f"--topic {pair!r}: expected NAME=TOPIC, e.g. ego=/odom")
        if name not in topics:
            raise TopicError(f"--topic {pair}: unknown name {name!r}; the names are "
                             f"{', '.join(topics)}")
        topics[name] = topic if topic.startswith("/") else "/" + topic
    names: dict[str, str] = {}
    for name, topic in topics.items():
        if topic in names:
            raise TopicError(f"--topic: {topic} is mapped to both {names[topic]} and {name}")
        names[topic] = name
    return topics


def is_bag(path: str | Path) -> bool:
    """Whether car-analyze reads `path` as a bag (a folder, a .db3, .mcap or ROS 1 .bag file)
    rather than as a CSV log."""
    path = Path(path)
    return path.is_dir() or path.suffix in BAG_SUFFIXES + (".bag",)


@functools.lru_cache(maxsize=None)
def typestore():
    """The message types of a bag without definitions: ROS 2 Humble's, plus ackermann_msgs'."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    for name, text in ACKERMANN_TYPES.items():
        store.register(get_types_from_msg(text, name))
    return store


def run_of(path: Path, scenarios: int, policies: tuple[str, ...]) -> tuple[int, str]:
    """(scenario, policy) of a bag from its name: the folder's, or for a single .db3 or .mcap
    file its own name without the suffix, else its folder's."""
    pattern = re.compile(rf"scenario(\d+)[_-]({'|'.join(map(re.escape, policies))})(?:[_-].*)?")
    names = [path.name] if path.is_dir() else [path.stem, path.resolve().parent.name]
    match = next((m for m in map(pattern.fullmatch, names) if m), None)
    if match is None:
        raise LogError(path, None, f"the bag's name {names[0]!r} does not say its run: name it "
                       f"{RUN_NAME}, policy one of {list(policies)}, e.g. "
                       f"`ros2 bag record -o scenario3_{policies[0]}_run1 ...`")
    scenario = int(match[1])
    if not scenario < scenarios:
        raise LogError(path, None, f"scenario {scenario} (from the bag's name) is not in this "
                       f"bundle (ids 0 .. {scenarios - 1})")
    return scenario, match[2]


def read_car_bag(path: str | Path, topics: Mapping[str, str], scenarios: int,
                 policies: Iterable[str], start_state) -> list[LoggedRun]:
    """The one run of the bag at `path`: its mapped topics' poses in the track frame, t from its
    first command on the `drive` topic; LogError names the bag and what is wrong in it."""
    path = Path(path)
    scenario, policy = run_of(_checked(path), scenarios, tuple(policies))
    samples = _read(path, topics)
    t0 = min(stamp for stamp, _, _ in samples[DRIVE])
    series = [_series(path, name, topics[name], samples[name], t0, start_state)
              for name in topics if name != DRIVE]
    t, poses = _aligned(path, series)
    return [LoggedRun(str(path), scenario, policy, t, poses[:, 0], poses[:, 1:], None, None)]


def _checked(path: Path) -> Path:
    """`path` when it can be a rosbag2: LogError for a missing path, a ROS 1 bag or a folder
    without the metadata.yaml that `ros2 bag record` writes."""
    if not path.exists():
        raise LogError(path, None, "cannot open (No such file or directory)")
    if path.suffix == ".bag":
        raise LogError(path, None, "a ROS 1 bag; car-analyze reads rosbag2 recordings (a folder "
                       "with metadata.yaml, or one .db3 or .mcap file)")
    if path.is_dir() and not (path / "metadata.yaml").is_file():
        raise LogError(path, None, "not a rosbag2 folder (no metadata.yaml in it; a recording "
                       "stopped before writing it can be given as its .db3 or .mcap file)")
    return path


def _read(path: Path, topics: Mapping[str, str]) -> dict[str, list[tuple]]:
    """name -> [(stamp ns, pose message or None, message type)] of each mapped topic, in the
    bag's order; LogError for a bag rosbags cannot read, a missing topic or a wrong type."""
    names = {topic: name for name, topic in topics.items()}
    samples: dict[str, list[tuple]] = {name: [] for name in topics}
    for conn, logged, msg in _messages(path, topics):
        samples[names[conn.topic]].append((_stamp(msg, logged), msg, conn.msgtype))
    for name, topic in topics.items():
        if not samples[name]:
            raise LogError(path, None, f"topic {topic} ({name}) has no messages")
    return samples


def _messages(path: Path, topics: Mapping[str, str]) -> list[tuple]:
    """(connection, receive time ns, message or None where its type is unknown) of the mapped
    topics; any failure inside rosbags is the bag's: a damaged file fails in many ways."""
    from rosbags.highlevel import AnyReader, AnyReaderError

    try:
        with AnyReader([path], default_typestore=typestore()) as reader:
            connections = _connections(path, reader.connections, topics)
            known = reader.typestore.types
            return [(conn, logged, reader.deserialize(raw, conn.msgtype)
                     if conn.msgtype in known else None)
                    for conn, logged, raw in reader.messages(connections=connections)]
    except LogError:
        raise
    except AnyReaderError as err:
        reason = str(err)
    except Exception as err:  # noqa: BLE001 - UnicodeDecodeError, struct.error, ... of a damaged file
        reason = f"{type(err).__name__}: {err}"
    reason = " ".join(reason.split())
    short = reason if len(reason) <= REASON_CHARS else reason[:REASON_CHARS - 3] + "..."
    raise LogError(path, None, f"cannot read the bag ({short})")


def _connections(path: Path, connections, topics: Mapping[str, str]) -> list:
    """The bag's connections of the mapped topics; LogError for a topic missing or of a type
    that is not a pose (the drive topic may be of any type: only its times are read)."""
    present: dict[str, set[str]] = {}
    for conn in connections:
        present.setdefault(conn.topic, set()).add(conn.msgtype)
    for name, topic in topics.items():
        if topic not in present:
            raise LogError(path, None, f"no topic {topic} ({name}) in the bag; it has "
                           f"{', '.join(sorted(present)) or 'no topics'} (map it: --topic "
                           f"{name}=TOPIC, with make TOPICS={name}=TOPIC)")
        wrong = sorted(present[topic] - set(POSE_TYPES))
        if name != DRIVE and wrong:
            raise LogError(path, None, f"topic {topic} ({name}) is {wrong[0]}; a pose topic "
                           f"is one of {', '.join(POSE_TYPES)}")
    return [c for c in connections if c.topic in set(topics.values())]


def _stamp(msg, logged_ns: int) -> int:
    """A message's time in ns: its header stamp, or the bag's receive time without a header."""
    header = getattr(msg, "header", None)
    return logged_ns if header is None else int(header.stamp.sec) * 10**9 + int(header.stamp.nanosec)


def _pose(msg, msgtype: str) -> tuple[float, float, float, str | None]:
    """(x, y, yaw, frame id without a leading / or None) of a PoseStamped, Odometry or Pose2D
    message."""
    if msgtype.endswith("/Pose2D"):
        return float(msg.x), float(msg.y), float(msg.theta), None
    pose = msg.pose.pose if msgtype.endswith("/Odometry") else msg.pose
    q = pose.orientation
    return (float(pose.position.x), float(pose.position.y), quaternion_yaw(q.x, q.y, q.z, q.w),
            msg.header.frame_id.lstrip("/"))


def _series(path: Path, name: str, topic: str, samples: list[tuple], t0: int,
            start_state) -> tuple[np.ndarray, np.ndarray]:
    """One topic's times (s since t0, increasing, the first at t <= 0) and track-frame poses
    (K, 3); an ego pose in the odom frame is mapped as ros2_policy_node.py maps its odometry."""
    t = np.asarray([(stamp - t0) * 1e-9 for stamp, _, _ in samples])
    poses = []
    for _, msg, msgtype in samples:
        x, y, yaw, frame = _pose(msg, msgtype)
        if frame == ODOM_FRAME and name != EGO:
            raise LogError(path, None, f"topic {topic} ({name}) is in the {ODOM_FRAME!r} frame; "
                           "other cars' poses must be in the track frame")
        poses.append(odom_to_track(start_state, x, y, yaw) if frame == ODOM_FRAME else (x, y, yaw))
    back = np.flatnonzero(np.diff(t) <= 0)
    if back.size:
        k = int(back[0]) + 1
        raise LogError(path, None, f"topic {topic} ({name}): message {k + 1} at t = {t[k]:g} s "
                       f"does not increase (message {k} at t = {t[k - 1]:g} s)")
    if t[0] > TIME_TOLERANCE_S:
        raise LogError(path, None, f"topic {topic} ({name}) starts at t = {t[0]:g} s after the "
                       "first command; the run needs a pose at t <= 0 (record from before the "
                       "policy starts)")
    return t, np.asarray(poses, np.float64)


def _aligned(path: Path, series: list[tuple[np.ndarray, np.ndarray]]
             ) -> tuple[np.ndarray, np.ndarray]:
    """All topics' sample times where every topic has a pose, and each topic's poses linearly
    interpolated there (yaw unwrapped): (K,), (K, topics, 3). Each topic's own samples are among
    those times, so the scorer's interpolation onto the simulator's steps is that of each topic."""
    lo, hi = max(t[0] for t, _ in series), min(t[-1] for t, _ in series)
    if hi < lo:
        raise LogError(path, None, f"the pose topics share no time: one ends at t = {hi:g} s, "
                       f"before another starts at t = {lo:g} s")
    grid = np.unique(np.concatenate([t for t, _ in series]))
    grid = grid[(grid >= lo) & (grid <= hi)]
    out = []
    for t, poses in series:
        poses = poses.copy()
        poses[:, 2] = np.unwrap(poses[:, 2])
        out.append(np.stack([np.interp(grid, t, poses[:, j]) for j in range(3)], axis=-1))
    return grid, np.stack(out, axis=1)
