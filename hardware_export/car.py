"""The 1/10-scale car target of a highway_car bundle: policy.onnx (+ nominal), its sidecar, the
scenarios as the other cars' trajectories, predicted outcomes, the outcome rule and a ROS 2 node.

Why: at the lab a person drives the other cars along the predicted failure scenarios and the
fixed prior sample (PRIOR_SAMPLE_SIZE i.i.d. prior scenarios) and runs the repaired and the
nominal policy on the car; `make car-analyze` scores the logged runs with outcome_rule.json.
Every policy.onnx is checked against the JAX policy with ONNX Runtime on each closed-loop
observation of every scenario before it is written.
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

PARITY_ATOL = 1e-4          # |ONNX Runtime - JAX| allowed on every observed step
OTHERS_ATOL = 1e-4          # m: other_cars.csv vs the rollout before the ego is done
NODE_TEMPLATE = Path(__file__).with_name("car_node.py")
SIDECAR = "policy.json"
OUTCOME_RULE = "outcome_rule.json"
PRIOR_SAMPLE_SIZE = 20      # the paper's hardware sample: i.i.d. prior scenarios per bundle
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


def outcome_rule(task) -> dict[str, Any]:
    """The simulator's scoring of a run, as numbers car-analyze rebuilds it from: the car and
    wall geometry of the collision check, the reward, the done rule, the cost J and J*."""
    cfg = _highway_config(task)
    return {
        "task": task.name, "dt_s": float(cfg.car.dt), "horizon_steps": int(cfg.horizon),
        "other_cars": len(cfg.others_init),
        "car_scale": cfg.car_scale, "car_length_m": cfg.car_length, "car_width_m": cfg.car_width,
        "corner_height_m": cfg.collision_z, "sdf_sharpness": cfg.sdf_sharpness,
        "walls": {"y_m": list(cfg.wall_y), "half_size_m": list(cfg.wall_half),
                  "rounding_m": cfg.wall_rounding},
        "speed_reward": cfg.speed_reward, "collision_penalty": cfg.penalty,
        "collision_sharpness": cfg.collision_sharpness, "softmin_sharpness": cfg.softmin_sharpness,
        "x_done_m": cfg.x_done, "failure_level": cfg.failure_level,
        "collision": "d = min over the ego's 4 footprint corners (car_length_m x car_width_m at "
                     "corner_height_m, rotated by the ego's yaw) of the smooth-union SDF "
                     "(sdf_sharpness) of the walls and the other cars (envs.render car shape at "
                     "car_scale, at their x, y, yaw); d < 0 is a collision",
        "reward": "r_k = speed_reward (x_k - x_(k-1)) / dt_s - collision_penalty "
                  "sigmoid(-collision_sharpness d_k) for steps k = 1 .. horizon_steps at t = k dt_s",
        "done": "after the first step with d_k < 0 or x_k > x_done_m: later rewards are 0",
        "cost": "J = logsumexp(-softmin_sharpness r) / softmin_sharpness over all horizon_steps "
                "rewards; J > failure_level is a failure",
    }


def log_format(n_cars: int) -> str:
    """The README's description of the car-analyze log (hardware_export.car_log reads it)."""
    from hardware_export.car_log import pose_columns

    cols = ", ".join(f"`{c}`" for c in ["scenario", "policy", "t"] + pose_columns(n_cars))
    return f"""Log format: a CSV file with a header line and one row per time sample of a run, with
the columns

{cols}

(any order; further columns are ignored). `scenario` is the scenario id above,
`policy` is `repaired` or `nominal`, `t` the time in s since the policy's first action (the
run must have a row at t <= 0), poses in the track frame (x, y in m, yaw in rad; other car i
in `car<i>_*`, in the order of `other_cars.csv`). Rows of one run may be at any rate; its
times must increase, and it must last until the run is done (a collision, x past the finish
line, or the horizon). The poses are interpolated linearly (yaw unwrapped) to the simulator's
steps. One run per scenario and policy in a file; give repeated runs in further files. A
malformed log is refused with `error: <file>:<line>: ...` and exit code 2."""


def bag_format(n_cars: int) -> str:
    """The README's steps for recording a run as a rosbag2 (hardware_export.car_rosbag reads it)."""
    from hardware_export.car_rosbag import DRIVE, EGO, ODOM_FRAME, POSE_TYPES, RUN_NAME, default_topics

    topics = default_topics(n_cars)
    others = [name for name in topics if name not in (EGO, DRIVE)]
    types = ", ".join(f"`{t}`" for t in POSE_TYPES)
    return f"""Recording a run as a rosbag2 (one bag per run; ROS 2's `ros2 bag record`, .db3 or .mcap):

1. Name the bag after its run, `{RUN_NAME}`: `scenario`, the scenario id
   above, `_`, the policy (`repaired` or `nominal`), then anything (a run number), e.g.
   `ros2 bag record -o scenario3_nominal_run1 {' '.join(topics.values())}`.
   A repeated run of a scenario and policy is another bag (`..._run2`), scored as a further run.
2. Record these topics (the defaults; topics of other names are mapped with `TOPICS=`, step 4):
   - `{topics[EGO]}` (`{EGO}`): the car's odometry as `ros2_policy_node.py` reads it
     (`nav_msgs/msg/Odometry` in frame `{ODOM_FRAME}`, reset with the car at the start state of
     `policy.json`), mapped to the track frame as the node maps it. An ego pose in any other
     frame is taken as in the track frame (e.g. motion capture aligned with the track).
   - {', '.join(f'`{topics[n]}` (`{n}`)' for n in others)}: other car i's pose in the
     track frame (e.g. from motion capture; frame `{ODOM_FRAME}` is refused), car i in the order
     of `other_cars.csv`.
   - `{topics[DRIVE]}` (`{DRIVE}`): the node's commands; its first message is the policy's
     first action, t = 0 of the run (only its times are read: any message type).
   A pose topic may be {types}
   (yaw from the quaternion, or Pose2D's theta). Times are the header stamps (Pose2D has none:
   the bag's receive time), so the clocks of the machines that stamp them must agree.
3. Start recording before the node starts (each pose topic needs a message at or before the
   first command) and stop after the run is done (a collision, the finish line or the horizon).
4. Score the bags: `make car-analyze BUNDLE=<this folder> LOG="scenario3_nominal_run1
   scenario3_repaired_run1 ..."` (each a bag folder, or its single .db3 or .mcap file), with
   `TOPICS="{EGO}=/vesc/odom,car0=/mocap/car0/pose"` where the topics have other names
   (`--topic NAME=TOPIC`, repeated, for `python -m hardware_export.car_analyze`). Bags and CSV
   logs may be given together; the report names the topics it read.

Each topic's poses are interpolated linearly (yaw unwrapped) to the simulator's steps, as the
CSV's are. A bag that cannot be scored (unreadable, not named after its run, a mapped topic
missing or not a pose, times that do not increase, a pose topic that starts after the first
command, or a recording that stops before the run is done) is refused with
`error: <bag>: ...` and exit code 2."""


def _first_true_time(flags: np.ndarray, times: np.ndarray) -> float | None:
    hit = np.flatnonzero(flags)
    return float(times[hit[0]]) if hit.size else None


def _highway_config(task):
    """The task's envs.highway.task.HighwayConfig (its name's config, the task's horizon),
    checked against the task's metadata for what the other cars' trajectories depend on."""
    import dataclasses

    from envs.highway.task import _config

    meta = task.metadata
    cfg = dataclasses.replace(_config(task.name), horizon=int(meta["horizon"]))
    same = (np.allclose(np.asarray(cfg.others_init, float), np.asarray(meta["others_init"], float))
            and np.allclose(np.asarray(cfg.nominal_waypoints, float),
                            np.asarray(meta["nominal_waypoints"], float))
            and float(cfg.car.dt) == float(meta["dt_s"]))
    if not same:
        raise BundleError(f"{task.name}: the task's metadata does not match envs.highway.task's "
                          "config (other cars' start, waypoints or dt)")
    return cfg


def others_trajectories(task, phis) -> np.ndarray:
    """(S, T + 1, n, 4) the other cars' states [x, y, yaw, v] at t = 0, dt, .., T dt for each
    scenario phi: envs.highway.task.others_trajectory, which does not depend on the policy (the
    closed-loop rollout's `others` stop once the ego is done; these do not)."""
    import jax
    import jax.numpy as jnp

    from envs.highway.task import others_trajectory

    cfg = _highway_config(task)
    traj = jax.jit(jax.vmap(lambda phi: others_trajectory(cfg, phi)))(
        jnp.asarray(np.asarray(phis, np.float32)))
    return np.asarray(traj, np.float64)


def depth_range(task) -> dict[str, Any]:
    """What the simulator's camera can see, for policy.json and the ROS node: an object is a hit
    only nearer than render.max_dist along its pixel's ray and below render.scene_top (the ray
    leaves the scene slab there: sky); beyond that the renderer writes render.miss_depth. On the
    depth image (along the camera axis) that is a per-pixel limit min(max_dist, slab exit) * cos
    (angle between the pixel's ray and the camera axis), so a real camera's returns from the
    room above the track walls become no return, as in training."""
    import jax.numpy as jnp

    from envs.render.camera import camera_rays
    from envs.render.trace import slab_exit
    from envs.road import mounted_camera

    meta = task.metadata
    render, cam = meta["render"], meta["camera"]
    rows, cols = int(render["height"]), int(render["width"])
    camera = mounted_camera(jnp.zeros(4, jnp.float32), float(cam["mount_forward_m"]),
                            float(cam["height_m"]), float(cam["vfov_rad"]), float(cam["pitch_down_rad"]))
    origin, dirs, forward = camera_rays(camera, cols, rows)
    cos = sum(np.asarray(dirs[i], np.float64) * float(forward[i]) for i in range(3))
    max_dist = float(render["max_dist"])
    ray_limit = np.asarray(slab_exit(float(origin[2]), dirs[2], render["scene_top"], max_dist), np.float64)
    return {"max_range_m": max_dist, "scene_top_m": render["scene_top"],
            "miss_value_m": float(render["miss_depth"]),
            "rule": "a return at or beyond its pixel's limit (depth >= depth_limit_m[row][col]: "
                    "range along the ray >= max_range_m, or above scene_top_m) is no return: "
                    "depth = miss_value_m, as the simulator's camera; nearer depths pass unchanged",
            "depth_limit_m": (ray_limit * cos).tolist()}


@dataclass
class CarTarget:
    """highway_car on the 1/10-scale car: ONNX policies, scenarios, predictions, ROS 2 node."""

    name: str = "f1tenth_car"
    files = ("policy.onnx", "policy_nominal.onnx", "policy.json", "other_cars.csv",
             "predicted_outcomes.csv", OUTCOME_RULE, "ros2_policy_node.py")
    prior_sample_size = PRIOR_SAMPLE_SIZE
    units = {
        "time": ("s", "time at the end of each 0.1 s step"),
        "ego": ("m, m, rad, m/s", "ego state [x, y, yaw, v] after each step, track frame"),
        "others": ("m, m, rad, m/s", "other cars' states (step, car, [x, y, yaw, v]), track frame, "
                   "held with the ego's once it is done (other_cars.csv: as they drive on)"),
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
            err = parity(data, ctx.all_simulations(policy), ego_init)
            if not err <= PARITY_ATOL:
                raise BundleError(f"{filename}: ONNX Runtime differs from the JAX policy by {err:.3g} "
                                  f"on the closed-loop observations (allowed {PARITY_ATOL})")
            save_model(model, folder / filename)
            checks[policy] = err
        (folder / SIDECAR).write_text(json.dumps(self.sidecar(ctx, spec, checks), indent=2) + "\n")
        self._write_scenarios(ctx, folder / "other_cars.csv")
        self._write_outcomes(ctx, folder / "predicted_outcomes.csv")
        (folder / OUTCOME_RULE).write_text(json.dumps(outcome_rule(ctx.task), indent=2) + "\n")
        shutil.copyfile(NODE_TEMPLATE, folder / "ros2_policy_node.py")
        n, prior = ctx.scenarios, ctx.prior_scenarios
        steps = ctx.simulations["repaired"]["ego"].shape[1]
        return [
            BundleFile("policy.onnx", f"the repaired policy, ONNX opset {OPSET}: depth (N, 12, 16) m, "
                       "ego_state (N, 4), progress (N, 1) in, action (N, 2) [accel m/s^2, steer rad] out"),
            BundleFile("policy_nominal.onnx", "the nominal (initial) policy, same interface, for "
                       "the before/after comparison"),
            BundleFile(SIDECAR, "inputs, outputs, shapes, units, normalisation, control rate, action "
                       "bounds, frames, camera and the ONNX Runtime parity check"),
            BundleFile("other_cars.csv", f"({n} predicted failure + {prior} prior sample) scenarios x "
                       f"{steps + 1} times x 2 cars: the other cars' trajectories in the track frame "
                       "(m, s, rad, m/s), to drive or script; independent of the policy (they drive "
                       "on after an ego collision)"),
            BundleFile("predicted_outcomes.csv", "per scenario (id, kind, index) and policy: "
                       "predicted cost, failure, collision time, closest distance, final position"),
            BundleFile(OUTCOME_RULE, "the simulator's rule that scores a run (car geometry, walls, "
                       "reward, done, cost J, J*), used by `make car-analyze` on logged runs"),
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
                            "returns at or beyond the simulator camera's range (depth_range) must "
                            "be fed as no return (ros2_policy_node.py does); no other normalisation"},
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
            "depth_range": depth_range(ctx.task),
            "policy": {"kind": "LQR tracking of a waypoint plan + vision braking + 0.1 x tanh MLP "
                               "residual on depth",
                       "plan_points": spec["plan_shape"][0], "mlp_layers": spec["mlp_layers"],
                       "gain": spec["gain"], "brake": spec["brake"]},
            "parity": {"runtime": "onnxruntime CPU", "max_abs_error": checks,
                       "tolerance": PARITY_ATOL,
                       "on": "every step of every scenario's closed-loop rollout (predicted "
                             "failures and the prior sample)"},
        }

    def _write_scenarios(self, ctx: BundleContext, path: Path) -> None:
        # The other cars' own trajectories: the closed-loop rollout freezes them with the ego once
        # it is done (collision or finish), but on the track they drive on regardless.
        sim = ctx.all_simulations("repaired")
        others = others_trajectories(ctx.task, ctx.all_phis())              # (S, T + 1, n, 4)
        recorded = np.asarray(sim["others"], np.float64)                     # (S, T, n, 4)
        if others.shape[:2] != (recorded.shape[0], recorded.shape[1] + 1):
            raise BundleError(f"other_cars.csv: trajectories {others.shape} do not fit the "
                              f"simulation's {recorded.shape}")
        # before the ego is done the rollout's other cars are these trajectories: check it
        done_before = np.concatenate([np.zeros_like(np.asarray(sim["done"][:, :1], bool)),
                                      np.asarray(sim["done"][:, :-1], bool)], axis=1)
        live = ~done_before
        err = float(np.max(np.abs(recorded - others[:, 1:])[live], initial=0.0))
        if not err <= OTHERS_ATOL:
            raise BundleError(f"other_cars.csv: the other cars' trajectories differ from the "
                              f"simulation's by {err:.3g} m before the ego is done")
        times = np.concatenate([[0.0], np.asarray(sim["time"][0], np.float64)])
        tmp = path.with_name(path.name + ".tmp")
        with open(tmp, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["scenario", "kind", "index", "car", "time_s", "x_m", "y_m", "yaw_rad",
                        "v_mps"])
            for s, kind, index in ctx.labels():
                states = others[s]                                           # (T + 1, n, 4)
                for car in range(states.shape[1]):
                    for k, t in enumerate(times):
                        w.writerow([s, kind, index, car, f"{t:.3f}",
                                    *(f"{v:.5f}" for v in states[k, car])])
        tmp.replace(path)

    def _write_outcomes(self, ctx: BundleContext, path: Path) -> None:
        tmp = path.with_name(path.name + ".tmp")
        with open(tmp, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["scenario", "kind", "index", "policy", "cost", "failure", "collided",
                        "collision_time_s", "min_distance_m", "final_x_m", "final_y_m"])
            for policy in POLICY_FILES:
                sim = ctx.all_simulations(policy)
                for s, kind, index in ctx.labels():
                    t_hit = _first_true_time(np.asarray(sim["d_min"][s]) < 0, np.asarray(sim["time"][s]))
                    cost = float(sim["cost"][s])
                    w.writerow([s, kind, index, policy, f"{cost:.5f}", int(cost > ctx.task.failure_level),
                                int(bool(sim["collided"][s])), "" if t_hit is None else f"{t_hit:.1f}",
                                f"{float(np.min(sim['d_min'][s])):.4f}",
                                f"{float(sim['ego'][s, -1, 0]):.4f}", f"{float(sim['ego'][s, -1, 1]):.4f}"])
        tmp.replace(path)

    def readme(self, ctx: BundleContext) -> str:
        sims = {p: ctx.all_simulations(p) for p in POLICY_FILES}
        rows = []
        for s, kind, index in ctx.labels():
            cells = [f"{float(sims[p]['cost'][s]):.3f}"
                     f"{' (collides)' if bool(sims[p]['collided'][s]) else ''}"
                     for p in POLICY_FILES]
            rows.append(f"| {s} | {kind} | {index} | {cells[0]} | {cells[1]} |")
        table = "\n".join(rows)
        n_cars = len(ctx.task.metadata["others_init"])
        rng, steps = depth_range(ctx.task), int(ctx.task.metadata["horizon"])
        horizon = car_policy_spec()["horizon_s"]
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
odometry to the track frame from there. Depth returns at or beyond the simulated camera's
range ({rng['max_range_m']:g} m along each pixel's ray, `depth_range` in `policy.json`) are fed to
the policy as no return, as in simulation. Hold the deadman as usual; the node sends the
simulation's {steps} actions (the last at t = {horizon:g} s), then zero speed and steering.

Scenarios: ids 0 to {ctx.scenarios - 1} are the predicted failure scenarios (kind
`predicted_failure`, rows of `failures.parquet`), ids {ctx.scenarios} to
{ctx.scenarios + ctx.prior_scenarios - 1} the fixed prior sample (kind `prior_sample`, rows of
`prior_sample.parquet`). Run both policies on every scenario. Other cars: `other_cars.csv` gives
each scenario's two trajectories (track frame, m, s) to drive by hand, with a follow-the-carrot
script, or to print as floor marks. They do not depend on the policy: the other cars drive them
to the end even where the ego collides (the simulation stops its state there, not theirs).
Predicted cost J (failure above {ctx.task.failure_level}) of each scenario
(`predicted_outcomes.csv` has more):

| scenario | kind | index | repaired | nominal |
| --- | --- | --- | --- | --- |
{table}

## Scoring the runs at the lab

`make car-analyze BUNDLE=<this folder> LOG=<log.csv>` (or `python -m hardware_export.car_analyze
BUNDLE LOG [LOG ...] [--topic NAME=TOPIC ...] [--json OUT]`) scores each logged run with the
simulator's rule, written in `{OUTCOME_RULE}`, and prints each run's hardware and predicted cost
J, failure, collision and closest distance, then per scenario kind and policy the hardware
failure rate with a 95% Clopper-Pearson interval next to the predicted rate on the same
scenarios (`--json OUT` writes it too; nothing is written when a log is refused). A log is a
CSV of poses or a rosbag2 recording of one run.

{log_format(n_cars)}

{bag_format(n_cars)}
"""
