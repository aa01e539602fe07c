"""ROS 2 node for the 1/10-scale car: depth image + odometry in, AckermannDriveStamped out.

Shipped in a highway_car bundle as ros2_policy_node.py, next to policy.onnx and policy.json.
The inference core (`PolicyCore`) is plain numpy + onnxruntime and is tested without ROS; only
`main()` imports rclpy and the message types. Run (in the bundle folder, ROS 2 sourced):
    python3 ros2_policy_node.py --ros-args -p model:=policy.onnx -p depth_topic:=/camera/depth/image_rect_raw
"""

from __future__ import annotations

import json
import math
import os
import sys

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))


def quaternion_yaw(x: float, y: float, z: float, w: float) -> float:
    """Heading (rad) of a unit quaternion, rotation about +z."""
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def odom_to_track(start, odom_x: float, odom_y: float, odom_yaw: float) -> tuple[float, float, float]:
    """An odometry pose (odometry reset with the car at start = (x0, y0, yaw0, ...) of the track
    frame) -> (x, y, yaw) in the track frame; car-analyze maps a logged ego odometry the same way."""
    x0, y0, yaw0 = (float(v) for v in start[:3])
    c, s = math.cos(yaw0), math.sin(yaw0)
    return x0 + c * odom_x - s * odom_y, y0 + s * odom_x + c * odom_y, yaw0 + odom_yaw


def depth_image_to_metres(image: np.ndarray, encoding: str, rows: int, cols: int,
                          depth_limit_m, miss_value_m: float = 0.0) -> np.ndarray:
    """A camera depth image (16UC1 mm or 32FC1 m, any size) -> (rows, cols) float32 metres:
    nearest pixel at each target cell's centre. As the simulator's camera: no return (0, NaN,
    inf) and returns at or beyond its range (depth >= depth_limit_m, a scalar or the (rows, cols)
    per-pixel limit of policy.json's depth_range) become miss_value_m; nearer depths pass as is."""
    if encoding in ("16UC1", "mono16"):
        metres = np.asarray(image, np.float32) / 1000.0
    elif encoding == "32FC1":
        metres = np.asarray(image, np.float32)
    else:
        raise ValueError(f"depth encoding {encoding!r} not supported; use 16UC1 (mm) or 32FC1 (m)")
    if metres.ndim != 2:
        raise ValueError(f"depth image must be 2-D, got shape {metres.shape}")
    h, w = metres.shape
    r = ((np.arange(rows) + 0.5) * h / rows).astype(int)
    c = ((np.arange(cols) + 0.5) * w / cols).astype(int)
    small = metres[np.ix_(r, c)]
    limit = np.broadcast_to(np.asarray(depth_limit_m, np.float64), small.shape)
    hit = np.isfinite(small) & (small > 0) & (small < limit)
    return np.where(hit, small, np.float32(miss_value_m)).astype(np.float32)


class PolicyCore:
    """policy.onnx + policy.json: observations -> (acceleration, steering) and a drive command."""

    def __init__(self, model_path: str, sidecar_path: str | None = None):
        import onnxruntime as ort

        sidecar_path = sidecar_path or os.path.join(os.path.dirname(os.path.abspath(model_path)),
                                                    "policy.json")
        with open(sidecar_path) as f:
            self.spec = json.load(f)
        self.session = ort.InferenceSession(model_path, providers=["CPUExecutionProvider"])
        names = [i.name for i in self.session.get_inputs()]
        expected = [i["name"] for i in self.spec["inputs"]]
        if sorted(names) != sorted(expected):
            raise ValueError(f"{model_path}: inputs {names}, {sidecar_path} says {expected}")
        self.rows = int(self.spec["camera"]["height_px"])
        self.cols = int(self.spec["camera"]["width_px"])
        self.x0, self.y0, self.yaw0, self.v0 = self.spec["start_state"]["ego_init"]
        self.horizon_s = float(self.spec["horizon_s"])
        self.dt = float(self.spec["dt_s"])
        self.steps = int(self.spec["steps"])          # actions per run, the last at horizon_s
        self.bounds = self.spec["action_bounds"]
        if "depth_range" not in self.spec:
            raise ValueError(f"{sidecar_path}: no depth_range (the simulator camera's far cutoff); "
                             "export the bundle again")
        rng = self.spec["depth_range"]
        self.depth_limit = np.asarray(rng["depth_limit_m"], np.float64)
        if self.depth_limit.shape != (self.rows, self.cols):
            raise ValueError(f"{sidecar_path}: depth_range.depth_limit_m has shape "
                             f"{self.depth_limit.shape}, the camera is {(self.rows, self.cols)}")
        self.miss_value = float(rng["miss_value_m"])
        self.actions_sent = 0

    def preprocess(self, image: np.ndarray, encoding: str) -> np.ndarray:
        """A camera depth image -> the (rows, cols) metres the policy saw in simulation."""
        return depth_image_to_metres(image, encoding, self.rows, self.cols, self.depth_limit,
                                     self.miss_value)

    def track_state(self, odom_x: float, odom_y: float, odom_yaw: float, speed: float) -> np.ndarray:
        """Odometry (reset at the start pose) -> [x, y, yaw, v] in the track frame."""
        pose = odom_to_track((self.x0, self.y0, self.yaw0), odom_x, odom_y, odom_yaw)
        return np.array([*pose, speed], np.float32)

    def act(self, depth_m: np.ndarray, ego_state: np.ndarray, elapsed_s: float) -> tuple[float, float]:
        """One control step: depth (rows, cols) m, ego_state (4,) track frame, time since start."""
        feeds = {"depth": np.asarray(depth_m, np.float32).reshape(1, self.rows, self.cols),
                 "ego_state": np.asarray(ego_state, np.float32).reshape(1, 4),
                 "progress": np.array([[elapsed_s / self.horizon_s]], np.float32)}
        accel, steer = self.session.run(["action"], feeds)[0][0]
        return float(accel), float(steer)

    def drive_command(self, accel: float, steer: float, speed: float) -> dict:
        """AckermannDrive fields: the speed the bicycle model would reach after one step."""
        return {"speed": max(0.0, speed + accel * self.dt), "acceleration": accel,
                "steering_angle": steer, "steering_angle_velocity": 0.0, "jerk": 0.0}

    def finished(self) -> bool:
        """True once all `steps` actions are out (as the simulation: steps actions, the last at
        t = (steps - 1) dt = horizon_s); counted, not timed, so clock jitter cannot drop one."""
        return self.actions_sent >= self.steps

    def tick(self, depth_m: np.ndarray, ego_state: np.ndarray, elapsed_s: float) -> dict | None:
        """One control-timer tick: the next action's drive command, or None after the last one
        (then the node publishes zero speed and steering)."""
        if self.finished():
            return None
        accel, steer = self.act(depth_m, ego_state, elapsed_s)
        self.actions_sent += 1
        return self.drive_command(accel, steer, float(ego_state[3]))


def main(argv=None) -> int:  # pragma: no cover - needs a ROS 2 installation
    import rclpy
    from ackermann_msgs.msg import AckermannDriveStamped
    from nav_msgs.msg import Odometry
    from rclpy.node import Node
    from sensor_msgs.msg import Image

    class RadiumPolicyNode(Node):
        def __init__(self):
            super().__init__("radium_policy")
            model = self.declare_parameter("model", os.path.join(HERE, "policy.onnx")).value
            depth_topic = self.declare_parameter("depth_topic", "/camera/depth/image_rect_raw").value
            odom_topic = self.declare_parameter("odom_topic", "/odom").value
            drive_topic = self.declare_parameter("drive_topic", "/drive").value
            self.core = PolicyCore(model)  # far cutoff: policy.json depth_range (the sim's camera)
            self.depth = None
            self.state = None
            self.start = None
            self.create_subscription(Image, depth_topic, self.on_depth, 1)
            self.create_subscription(Odometry, odom_topic, self.on_odom, 1)
            self.publisher = self.create_publisher(AckermannDriveStamped, drive_topic, 1)
            self.create_timer(self.core.dt, self.on_timer)

        def on_depth(self, msg):
            dtype = np.uint16 if msg.encoding in ("16UC1", "mono16") else np.float32
            image = np.frombuffer(bytes(msg.data), dtype=dtype).reshape(msg.height, -1)[:, :msg.width]
            self.depth = self.core.preprocess(image, msg.encoding)

        def on_odom(self, msg):
            p, q = msg.pose.pose.position, msg.pose.pose.orientation
            self.state = self.core.track_state(p.x, p.y, quaternion_yaw(q.x, q.y, q.z, q.w),
                                               msg.twist.twist.linear.x)

        def on_timer(self):
            if self.depth is None or self.state is None:
                return
            now = self.get_clock().now().nanoseconds * 1e-9
            self.start = now if self.start is None else self.start
            elapsed = now - self.start
            msg = AckermannDriveStamped()
            msg.header.stamp = self.get_clock().now().to_msg()
            command = self.core.tick(self.depth, self.state, elapsed)
            for k, v in (command or {}).items():
                setattr(msg.drive, k, float(v))
            self.publisher.publish(msg)  # after the last action: zero speed and steering

    rclpy.init(args=argv)
    node = RadiumPolicyNode()
    try:
        rclpy.spin(node)
    except KeyboardInterrupt:
        pass
    finally:
        node.destroy_node()
        rclpy.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
