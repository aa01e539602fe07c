"""The Robotarium target of a search3v5 bundle: main.py and the .npy files it drives.

The task frame (arena centred at 0, metres, game seconds) maps to the Robotarium frame by a
uniform scale that keeps every path `BOUNDARY_MARGIN` inside the 3.2 m x 2.0 m testbed
(p_robotarium = scale * p_task), and time is stretched by `time_scale` so that no reference
waypoint moves faster than `REFERENCE_SPEED_LIMIT`, leaving the rest of the robots' 0.2 m/s to
the controller's feedback and the barrier certificates. Robots 0..ns-1 are the seekers, ns..
the hiders of the chosen scenario.
"""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hardware_export.bundle import BundleContext, BundleFile
from hardware_export.parquet import BundleError

BOUNDARY = (-1.6, 1.6, -1.0, 1.0)     # Robotarium x_min, x_max, y_min, y_max, m
TIME_STEP = 0.033                     # s per Robotarium iteration
MAX_LINEAR_VELOCITY = 0.2             # m/s, the robots' limit
REFERENCE_SPEED_LIMIT = 0.12          # m/s, fastest reference waypoint (60 % of the limit)
BOUNDARY_MARGIN = 0.15                # m between the scaled arena and the testbed's edge
MAIN_TEMPLATE = Path(__file__).with_name("robotarium_main.py")
CONFIG_FILE = "robotarium.json"


def poses_file_name(seekers: str, scenario: int) -> str:
    """What main.py saves the measured poses as (the analysis reads the run's choice from it)."""
    return f"poses_{seekers}_scenario{scenario}.npy"


def frame_scale(width: float, height: float, margin: float = BOUNDARY_MARGIN) -> float:
    x_half, y_half = (BOUNDARY[1] - BOUNDARY[0]) / 2, (BOUNDARY[3] - BOUNDARY[2]) / 2
    return float(min((x_half - margin) / (width / 2), (y_half - margin) / (height / 2)))


def max_speed(times: np.ndarray, paths: np.ndarray) -> float:
    """Fastest straight-line speed between consecutive samples; paths: (..., T, agents, 2)."""
    step = np.linalg.norm(np.diff(paths, axis=-3), axis=-1)        # (..., T-1, agents)
    dt = np.diff(times).reshape((-1, 1))
    return float(np.max(step / dt))


@dataclass
class RobotariumTarget:
    """search3v5 on the Robotarium (ecosystem notes §5.1): numpy-only main.py + .npy files."""

    name: str = "robotarium"
    files = ("main.py", "robotarium.json", "time.npy", "seekers_repaired.npy", "seekers_nominal.npy",
             "hiders.npy")
    units = {
        "time": ("s", "game time of each state"),
        "seeker_positions": ("m", "seeker positions (time, seeker, xy), task frame"),
        "hider_positions": ("m", "hider positions (time, hider, xy), task frame"),
        "seeker_targets": ("m", "soft-clipped Bézier targets of the seekers (time, seeker, xy)"),
        "hider_targets": ("m", "soft-clipped Bézier targets of the hiders (time, hider, xy)"),
        "hider_margin": ("m", "soft closest approach minus the sensing radius, per hider"),
        "hider_min_distance": ("m", "exact closest approach of any seeker, per hider"),
        "hider_closest_seeker": ("index", "seeker of the closest approach, per hider"),
        "hider_closest_time": ("s", "game time of the closest approach, per hider"),
        "hider_detected": ("bool", "1 if the hider came within the sensing radius"),
        "escaped": ("count", "hiders never within the sensing radius"),
        "cost": ("m", "J, softmax over hiders of the margins (J > 0: an escape)"),
    }

    def plan(self, ctx: BundleContext) -> dict[str, Any]:
        """Everything main.py needs, in the Robotarium frame: paths, times, initial poses."""
        meta = ctx.task.metadata
        scale = frame_scale(meta["arena_width_m"], meta["arena_height_m"])
        game_times = ctx.simulations["repaired"]["time"][0].astype(np.float64)
        seekers = {p: scale * ctx.simulations[p]["seeker_positions"][0].astype(np.float64)
                   for p in ("repaired", "nominal")}                  # (T, ns, 2)
        hiders = scale * ctx.simulations["repaired"]["hider_positions"].astype(np.float64)
        game_speed = max(max_speed(game_times, s) for s in seekers.values())
        game_speed = max(game_speed, max_speed(game_times, hiders))   # m/s, Robotarium frame
        time_scale = max(1.0, np.ceil(100 * game_speed / REFERENCE_SPEED_LIMIT) / 100)
        times = time_scale * game_times
        reference_speed = max(max(max_speed(times, s) for s in seekers.values()),
                              max_speed(times, hiders))
        if reference_speed > REFERENCE_SPEED_LIMIT + 1e-9:
            raise BundleError(f"{CONFIG_FILE}: reference speed {reference_speed:.3f} m/s exceeds "
                              f"{REFERENCE_SPEED_LIMIT} m/s after time scaling")
        lo_x, hi_x, lo_y, hi_y = BOUNDARY
        everything = np.concatenate([hiders.reshape(-1, 2)] + [s.reshape(-1, 2) for s in seekers.values()])
        inside = (everything[:, 0] > lo_x + 0.05) & (everything[:, 0] < hi_x - 0.05) & \
                 (everything[:, 1] > lo_y + 0.05) & (everything[:, 1] < hi_y - 0.05)
        if not inside.all():
            raise BundleError(f"{CONFIG_FILE}: a reference path leaves the Robotarium boundary")
        costs = ctx.simulations["repaired"]["cost"]
        default = int(np.argmax(costs))           # the scenario hardest for the repaired seekers
        starts = []
        for k in range(ctx.scenarios):
            p0 = np.concatenate([seekers["repaired"][0], hiders[k, 0]])
            d = np.linalg.norm(p0[:, None] - p0[None], axis=-1) + np.eye(len(p0)) * 1e9
            starts.append(float(d.min()))
        config = {
            "task": ctx.task.name, "run_id": ctx.summary["run_id"],
            "n_seekers": int(meta["n_seekers"]), "n_hiders": int(meta["n_hiders"]),
            "robots": "0..n_seekers-1 seekers, then the hiders",
            "scenarios": ctx.scenarios, "default_scenario": default, "default_seekers": "repaired",
            "seekers_choices": ["repaired", "nominal"],
            "frame": {"scale": scale, "offset_m": [0.0, 0.0],
                      "task_to_robotarium": "p_robotarium = scale * p_task + offset",
                      "boundary_m": list(BOUNDARY), "margin_m": BOUNDARY_MARGIN},
            "time": {"robotarium_time_step_s": TIME_STEP, "time_scale": float(time_scale),
                     "robotarium_to_game": "t_game = t_robotarium / time_scale",
                     "duration_s": float(times[-1]),
                     "iterations": int(np.ceil(times[-1] / TIME_STEP)) + 1},
            "speed": {"max_linear_velocity_mps": MAX_LINEAR_VELOCITY,
                      "reference_speed_limit_mps": REFERENCE_SPEED_LIMIT,
                      "max_waypoint_speed_unscaled_mps": game_speed,
                      "max_waypoint_speed_mps": reference_speed},
            "controller": {"position_gain": 1.0, "si_speed_limit_mps": 0.18,
                           "projection_distance_m": 0.05, "safety_radius_m": 0.15,
                           "barrier_gain": 100.0, "wheel_speed_fraction": 0.95,
                           "start_separation_m": 0.25},
            "sensing_radius_task_m": float(meta["sensing_radius_m"]),
            "min_start_separation_m": starts,
            "predicted": {p: {"cost": ctx.simulations[p]["cost"].tolist(),
                              "escaped": ctx.simulations[p]["escaped"].tolist()}
                          for p in ("repaired", "nominal")},
            "poses_file": "poses_{seekers}_scenario{scenario}.npy",
        }
        arrays = {"time.npy": times, "seekers_repaired.npy": seekers["repaired"],
                  "seekers_nominal.npy": seekers["nominal"], "hiders.npy": hiders}
        return {"config": config, "arrays": arrays}

    def write_files(self, ctx: BundleContext, folder: Path) -> list[BundleFile]:
        plan = self.plan(ctx)
        shutil.copyfile(MAIN_TEMPLATE, folder / "main.py")
        for name, values in plan["arrays"].items():
            np.save(folder / name, np.ascontiguousarray(values, np.float64), allow_pickle=False)
        (folder / CONFIG_FILE).write_text(json.dumps(plan["config"], indent=2) + "\n")
        c = plan["config"]
        ns, nh, T = c["n_seekers"], c["n_hiders"], len(plan["arrays"]["time.npy"])
        return [
            BundleFile("main.py", "the Robotarium script (numpy + rps only): drives seekers and "
                       "hiders along their paths, saves the measured poses"),
            BundleFile(CONFIG_FILE, "frame transform, time scaling, speeds, controller settings, "
                       "default scenario and the simulation's predictions, read by main.py"),
            BundleFile("time.npy", f"({T},) Robotarium time of each path sample, s"),
            BundleFile("seekers_repaired.npy", f"({T}, {ns}, 2) repaired seeker paths, Robotarium "
                       "frame, m"),
            BundleFile("seekers_nominal.npy", f"({T}, {ns}, 2) nominal (initial) seeker paths, "
                       "Robotarium frame, m"),
            BundleFile("hiders.npy", f"({ctx.scenarios}, {T}, {nh}, 2) hider paths of every failure "
                       "scenario, Robotarium frame, m"),
        ]

    def readme(self, ctx: BundleContext) -> str:
        c = self.plan(ctx)["config"]
        pred = c["predicted"]
        rows = "\n".join(
            f"| {k} | {pred['repaired']['cost'][k]:.3f} | {pred['repaired']['escaped'][k]} | "
            f"{pred['nominal']['cost'][k]:.3f} | {pred['nominal']['escaped'][k]} | "
            f"{c['min_start_separation_m'][k]:.2f} |" for k in range(c["scenarios"]))
        t, s = c["time"], c["speed"]
        return f"""
## On the Robotarium

Upload `main.py` with `robotarium.json`, `time.npy`, `seekers_repaired.npy`,
`seekers_nominal.npy` and `hiders.npy`. It drives {c['n_seekers']} seekers (robots
0..{c['n_seekers'] - 1}) and {c['n_hiders']} hiders along their paths with a unicycle position
controller behind the Robotarium's barrier certificates (boundary included), for
{t['iterations']} iterations ({t['duration_s']:.1f} s). Pick the run with the constants at the top
of main.py (`SEEKERS = "repaired"` or `"nominal"`, `SCENARIO = None` for the default scenario
{c['default_scenario']}, the one hardest for the repaired seekers) or, in the simulator,
`python main.py --seekers nominal --scenario 2` (add `--no-figure` to run headless: PyPI's
robotarium-python-simulator 0.0.0 cannot draw its figure with current matplotlib). Each run saves the measured poses as
`poses_<seekers>_scenario<k>.npy` ((iterations + 1, 3, robots): x, y, heading per iteration, every
{t['robotarium_time_step_s']} s) and the same as CSV text.

Frames: p_robotarium = {c['frame']['scale']:.4f} * p_task (the arena scaled to stay
{c['frame']['margin_m']} m inside the testbed); t_robotarium = {t['time_scale']} * t_game. The fastest
path waypoint then moves at {s['max_waypoint_speed_mps']:.3f} m/s (unscaled
{s['max_waypoint_speed_unscaled_mps']:.3f} m/s), below {s['reference_speed_limit_mps']} m/s, so the
controller has the rest of the robots' {s['max_linear_velocity_mps']} m/s to correct errors.

After the run: `make robotarium-analyze BUNDLE=<this folder> POSES=poses_repaired_scenario{c['default_scenario']}.npy`
computes the search cost and the hiders that escaped from the measured seekers, next to the
simulation's prediction:

| scenario | repaired J | repaired escaped | nominal J | nominal escaped | closest start, m |
| --- | --- | --- | --- | --- | --- |
{rows}
"""
