"""The 1/10-scale car target of a highway_car bundle: policy.onnx (+ nominal), its sidecar, the
failure scenarios as the other cars' trajectories, predicted outcomes, and a ROS 2 node.

Why: at the lab a person drives the other cars along the predicted failure scenarios and runs
the repaired (and the nominal) policy on the car. Every policy.onnx is checked against the JAX
policy with ONNX Runtime on each closed-loop observation of every scenario before it is written.
Frame: the task's track frame (x along the track, y lateral, lanes at y = +-0.5 m, yaw 0 = +x).
"""

from __future__ import annotations

import csv
import json
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hardware_export.bundle import BundleContext, BundleFile
from hardware_export.onnx_policy import OPSET, build_car_policy_model, run_onnx, save_model
from hardware_export.parquet import BundleError

PARITY_ATOL = 1e-4          # |ONNX Runtime - JAX| on every observed step (issue 6)
NODE_TEMPLATE = Path(__file__).with_name("car_node.py")
SIDECAR = "policy.json"
POLICY_FILES = {"repaired": "policy.onnx", "nominal": "policy_nominal.onnx"}


def car_policy_spec() -> dict:
    """envs.highway.policy.car_policy_layout() plus the depth image shape."""
    from envs.highway import policy as pol

    spec = pol.car_policy_layout()
    spec["depth_shape"] = list(pol.CAR_DEPTH_SHAPE)
    return spec


def observations(sim: dict[str, np.ndarray], ego_init) -> dict[str, np.ndarray]:
    """What the policy saw at each step of each scenario: depth (S, T, H, W), the state before
    the step (S, T, 4) (the ego's start, then the recorded post-step states), progress (T,)."""
    ego_after = np.asarray(sim["ego"], np.float32)                        # (S, T, 4)
    start = np.broadcast_to(np.asarray(ego_init, np.float32), ego_after[:, :1].shape)
    ego_before = np.concatenate([start, ego_after[:, :-1]], axis=1)
    steps = ego_after.shape[1]
    return {"depth": np.asarray(sim["camera_depth"], np.float32), "ego_state": ego_before,
            "progress": np.linspace(0.0, 1.0, steps, dtype=np.float32)}


def parity(model_bytes: bytes, sim: dict[str, np.ndarray], ego_init) -> float:
    """Largest |ONNX Runtime action - the JAX policy's recorded action| over all steps."""
    obs = observations(sim, ego_init)
    s, t = obs["ego_state"].shape[:2]
    actions = run_onnx(model_bytes, obs["depth"].reshape((s * t,) + obs["depth"].shape[2:]),
                       obs["ego_state"].reshape(s * t, 4), np.tile(obs["progress"], s))
    return float(np.max(np.abs(actions - np.asarray(sim["action"], np.float32).reshape(s * t, 2))))


def _first_true_time(flags: np.ndarray, times: np.ndarray) -> float | None:
    hit = np.flatnonzero(flags)
    return float(times[hit[0]]) if hit.size else None


@dataclass
class CarTarget:
    """highway_car on the 1/10-scale car (ecosystem notes §5.2, spec §6)."""

    name: str = "f1tenth_car"
    units = {
        "time": ("s", "time at the end of each 0.1 s step"),
        "ego": ("m, m, rad, m/s", "ego state [x, y, yaw, v] after each step, track frame"),
        "others": ("m, m, rad, m/s", "other cars' states (step, car, [x, y, yaw, v]), track frame"),
        "action": ("m/s^2, rad", "policy output [acceleration, steering] at each step"),
        "camera_depth": ("m", "depth image the policy saw at each step (12 x 16, 0 = no return)"),
        "reward": ("", "per-step reward"),
        "d_min": ("m", "smallest distance of the ego's corners to walls and cars after each step"),
        "done": ("bool", "episode over (collision or finish); state frozen after"),
        "collided": ("bool", "any d_min < 0"),
        "cost": ("", "J = -softmin(rewards); J > J* is a failure"),
    }

    def write_files(self, ctx: BundleContext, folder: Path) -> list[BundleFile]:
        spec = car_policy_spec()
        meta = ctx.task.metadata
        ego_init = meta["ego_init"]
        checks = {}
        for policy, filename in POLICY_FILES.items():
            model = build_car_policy_model(ctx.thetas[policy], spec)
            data = model.SerializeToString()
            err = parity(data, ctx.simulations[policy], ego_init)
            if not err <= PARITY_ATOL:
                raise BundleError(f"{filename}: ONNX Runtime differs from the JAX policy by {err:.3g} "
                                  f"on the closed-loop observations (allowed {PARITY_ATOL})")
            save_model(model, folder / filename)
            checks[policy] = err
        (folder / SIDECAR).write_text(json.dumps(self.sidecar(ctx, spec, checks), indent=2) + "\n")
        self._write_scenarios(ctx, folder / "other_cars.csv")
        self._write_outcomes(ctx, folder / "predicted_outcomes.csv")
        shutil.copyfile(NODE_TEMPLATE, folder / "ros2_policy_node.py")
        n, steps = ctx.scenarios, ctx.simulations["repaired"]["ego"].shape[1]
        return [
            BundleFile("policy.onnx", f"the repaired policy, ONNX opset {OPSET}: depth (N, 12, 16) m, "
                       "ego_state (N, 4), progress (N, 1) in, action (N, 2) [accel m/s^2, steer rad] out"),
            BundleFile("policy_nominal.onnx", "the nominal (initial) policy, same interface, for "
                       "the before/after comparison"),
            BundleFile(SIDECAR, "inputs, outputs, shapes, units, normalisation, control rate, action "
                       "bounds, frames, camera and the ONNX Runtime parity check"),
            BundleFile("other_cars.csv", f"{n} failure scenarios x {steps + 1} times x 2 cars: the other "
                       "cars' trajectories in the track frame (m, s, rad, m/s), to drive or script"),
            BundleFile("predicted_outcomes.csv", "per scenario and policy: predicted cost, failure, "
                       "collision time, closest distance, final position"),
            BundleFile("ros2_policy_node.py", "ROS 2 (rclpy) node: depth image + odometry in, "
                       "ackermann_msgs/AckermannDriveStamped out, ONNX Runtime inside"),
        ]

    def sidecar(self, ctx: BundleContext, spec: dict, checks: dict[str, float]) -> dict[str, Any]:
        meta = ctx.task.metadata
        cam = meta.get("camera", {})
        rows, cols = spec["depth_shape"]
        return {
            "task": ctx.task.name, "run_id": ctx.summary["run_id"], "git": ctx.summary.get("git"),
            "opset": OPSET, "files": POLICY_FILES,
            "inputs": [
                {"name": "depth", "shape": ["N", rows, cols], "dtype": "float32", "unit": "m",
                 "meaning": "depth along the camera axis, row 0 = image top; <= 0, NaN or inf = "
                            f"no return, replaced inside the graph by {spec['missing_depth_m']} m; "
                            "no other normalisation"},
                {"name": "ego_state", "shape": ["N", 4], "dtype": "float32", "unit": "m, m, rad, m/s",
                 "meaning": "[x, y, yaw, v] in the track frame: x along the track, y lateral "
                            "(lanes at y = -0.5 and +0.5), yaw 0 = +x, v forward speed"},
                {"name": "progress", "shape": ["N", 1], "dtype": "float32", "unit": "",
                 "meaning": f"elapsed time / {spec['horizon_s']} s, clipped to [0, 1] inside the graph"}],
            "outputs": [{"name": "action", "shape": ["N", 2], "dtype": "float32",
                         "unit": "m/s^2, rad", "meaning": "[acceleration, steering angle]"}],
            "action_bounds": spec["action_bounds"],
            "control_rate_hz": round(1.0 / float(meta["dt_s"]), 6), "dt_s": meta["dt_s"],
            "horizon_s": spec["horizon_s"], "steps": meta["horizon"],
            "start_state": {"ego_init": spec["ego_init"],
                            "meaning": "the car starts here in the track frame; odometry reset at "
                                       "the start maps to it (x = x0 + odom x, y = y0 + odom y)"},
            "axle_length_m": meta.get("axle_length_m"),
            "camera": {"width_px": cols, "height_px": rows, **cam},
            "policy": {"kind": "LQR tracking of a waypoint plan + vision braking + 0.1 x tanh MLP "
                               "residual on depth (spec §6)",
                       "plan_points": spec["plan_shape"][0], "mlp_layers": spec["mlp_layers"],
                       "gain": spec["gain"], "brake": spec["brake"]},
            "parity": {"runtime": "onnxruntime CPU", "max_abs_error": checks,
                       "tolerance": PARITY_ATOL,
                       "on": "every step of every failure scenario's closed-loop rollout"},
        }

    def _write_scenarios(self, ctx: BundleContext, path: Path) -> None:
        sim = ctx.simulations["repaired"]           # other cars do not depend on the policy
        others = np.asarray(sim["others"], np.float64)                       # (S, T, n, 4)
        init = np.asarray(ctx.task.metadata["others_init"], np.float64)      # (n, 4)
        times = np.concatenate([[0.0], np.asarray(sim["time"][0], np.float64)])
        tmp = path.with_name(path.name + ".tmp")
        with open(tmp, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["scenario", "car", "time_s", "x_m", "y_m", "yaw_rad", "v_mps"])
            for s in range(others.shape[0]):
                states = np.concatenate([init[None], others[s]], axis=0)   # (T + 1, n, 4)
                for car in range(states.shape[1]):
                    for k, t in enumerate(times):
                        w.writerow([s, car, f"{t:.3f}", *(f"{v:.5f}" for v in states[k, car])])
        tmp.replace(path)

    def _write_outcomes(self, ctx: BundleContext, path: Path) -> None:
        tmp = path.with_name(path.name + ".tmp")
        with open(tmp, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["scenario", "policy", "cost", "failure", "collided", "collision_time_s",
                        "min_distance_m", "final_x_m", "final_y_m"])
            for policy in POLICY_FILES:
                sim = ctx.simulations[policy]
                for s in range(ctx.scenarios):
                    t_hit = _first_true_time(np.asarray(sim["d_min"][s]) < 0, np.asarray(sim["time"][s]))
                    cost = float(sim["cost"][s])
                    w.writerow([s, policy, f"{cost:.5f}", int(cost > ctx.task.failure_level),
                                int(bool(sim["collided"][s])), "" if t_hit is None else f"{t_hit:.1f}",
                                f"{float(np.min(sim['d_min'][s])):.4f}",
                                f"{float(sim['ego'][s, -1, 0]):.4f}", f"{float(sim['ego'][s, -1, 1]):.4f}"])
        tmp.replace(path)

    def readme(self, ctx: BundleContext) -> str:
        rows = []
        for s in range(ctx.scenarios):
            cells = [f"{float(ctx.simulations[p]['cost'][s]):.3f}"
                     f"{' (collides)' if bool(ctx.simulations[p]['collided'][s]) else ''}"
                     for p in POLICY_FILES]
            rows.append(f"| {s} | {cells[0]} | {cells[1]} |")
        table = "\n".join(rows)
        return f"""
## On the car

`policy.onnx` is the whole repaired controller (opset {OPSET}; ONNX Runtime >= 1.14):
feed it the 16 x 12 depth image in metres, the ego state [x, y, yaw, v] in the track frame and
the progress (elapsed time / horizon), at the control rate in `policy.json` (10 Hz); it returns
[acceleration, steering]. `policy_nominal.onnx` is the policy before repair, for the comparison
run. Both were checked against the simulation's policy with ONNX Runtime on every step of every
scenario below (largest difference in `policy.json`, allowed {PARITY_ATOL}).

`ros2_policy_node.py` runs it on ROS 2: `python3 ros2_policy_node.py --ros-args -p
model:=policy.onnx` subscribes to a depth image (`depth_topic`, 16UC1 millimetres or 32FC1
metres) and odometry (`odom_topic`), and publishes `ackermann_msgs/AckermannDriveStamped` on
`/drive`. Reset the odometry with the car at the start state in `policy.json`; the node maps
odometry to the track frame from there. Hold the deadman as usual; the node stops at the
horizon.

Other cars: `other_cars.csv` gives each scenario's two trajectories (track frame, m, s) to
drive by hand, with a follow-the-carrot script, or to print as floor marks. Predicted cost J
(failure above {ctx.task.failure_level}) of each scenario (`predicted_outcomes.csv` has more):

| scenario | repaired | nominal |
| --- | --- | --- |
{table}
"""
