"""The Robotarium target of a search3v5 bundle: main.py and the .npy files it drives, for the
predicted failure scenarios and a fixed prior sample of PRIOR_SAMPLE_SIZE i.i.d. scenarios.

The task frame (arena centred at 0, metres, game seconds) maps to the Robotarium frame by a
uniform scale that keeps every path `BOUNDARY_MARGIN` inside the 3.2 m x 2.0 m testbed
(p_robotarium = scale * p_task), and time is stretched by `time_scale` so that no reference
waypoint moves faster than `REFERENCE_SPEED_LIMIT`, leaving the rest of the robots' 0.2 m/s to
the controller's feedback and the barrier certificates. Robots 0..ns-1 are the seekers, ns..
the hiders of the chosen scenario. Each run starts from initial poses the Robotarium's own
start-up reaches and drives a lead-in to its paths' starts (hardware_export.robotarium_start).
Scenario ids follow BundleContext.labels(): the predicted failures, then the prior sample, so
the lab runs both seeker choices on both kinds, as the paper's hardware comparison does.
"""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hardware_export.bundle import SCENARIO_KINDS, BundleContext, BundleFile
from hardware_export.parquet import BundleError
from hardware_export.robotarium_start import LEAD_IN_SETTLE_S, START_SEPARATION, plan_start

BOUNDARY = (-1.6, 1.6, -1.0, 1.0)     # Robotarium x_min, x_max, y_min, y_max, m
TIME_STEP = 0.033                     # s per Robotarium iteration
MAX_LINEAR_VELOCITY = 0.2             # m/s, the robots' limit
REFERENCE_SPEED_LIMIT = 0.12          # m/s, fastest reference waypoint (60 % of the limit)
BOUNDARY_MARGIN = 0.15                # m between the scaled arena and the testbed's edge
MAIN_TEMPLATE = Path(__file__).with_name("robotarium_main.py")
SEEKERS_CHOICES = ("repaired", "nominal")   # the order of initial_poses.npy's first axis
CONFIG_FILE = "robotarium.json"
INITIAL_POSES_FILE = "initial_poses.npy"
PRIOR_SAMPLE_SIZE = 20                # the paper's hardware sample: i.i.d. prior scenarios per bundle
SEEKER_PATH_ATOL = 1e-6               # m: the seekers' paths must not depend on the scenario


def poses_file_name(seekers: str, scenario: int) -> str:
    """What main.py saves the measured poses as (the analysis reads the run's choice from it)."""
    return f"poses_{seekers}_scenario{scenario}.npy"


def frame_scale(width: float, height: float, margin: float = BOUNDARY_MARGIN) -> float:
    """The largest task-to-Robotarium scale that keeps a width x height arena margin inside."""
    x_half, y_half = (BOUNDARY[1] - BOUNDARY[0]) / 2, (BOUNDARY[3] - BOUNDARY[2]) / 2
    return float(min((x_half - margin) / (width / 2), (y_half - margin) / (height / 2)))


def max_speed(times: np.ndarray, paths: np.ndarray) -> float:
    """Fastest straight-line speed between consecutive samples; paths: (..., T, agents, 2)."""
    step = np.linalg.norm(np.diff(paths, axis=-3), axis=-1)        # (..., T-1, agents)
    dt = np.diff(times).reshape((-1, 1))
    return float(np.max(step / dt))


def seeker_paths(positions: np.ndarray, seekers: str) -> np.ndarray:
    """(T, ns, 2) the seekers' path, shared by every scenario: main.py drives one seekers file
    against each scenario's hiders, so a path that differs between scenarios is refused."""
    positions = np.asarray(positions, np.float64)                    # (S, T, ns, 2)
    err = float(np.max(np.abs(positions - positions[:1])))
    if not err <= SEEKER_PATH_ATOL:
        raise BundleError(f"seekers_{seekers}.npy: the {seekers} seekers' paths differ between "
                          f"scenarios by {err:.3g} m (allowed {SEEKER_PATH_ATOL}): one seekers "
                          "file cannot serve every scenario")
    return positions[0]


@dataclass
class RobotariumTarget:
    """search3v5 on the Robotarium: a numpy-only main.py, its settings and the .npy paths it drives."""

    name: str = "robotarium"
    files = ("main.py", "robotarium.json", "time.npy", "seekers_repaired.npy", "seekers_nominal.npy",
             "hiders.npy", INITIAL_POSES_FILE)
    # prior scenarios per bundle; a class attribute, so that a test can make a smaller bundle
    prior_sample_size = PRIOR_SAMPLE_SIZE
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
        """Everything main.py needs, in the Robotarium frame: paths, times, initial poses, for
        every scenario of ctx.labels() (the predicted failures, then the prior sample)."""
        meta = ctx.task.metadata
        scale = frame_scale(meta["arena_width_m"], meta["arena_height_m"])
        sims = {p: ctx.all_simulations(p) for p in SEEKERS_CHOICES}
        labels = ctx.labels()
        game_times = sims["repaired"]["time"][0].astype(np.float64)
        seekers = {p: scale * seeker_paths(sims[p]["seeker_positions"], p)
                   for p in SEEKERS_CHOICES}                           # (T, ns, 2)
        hiders = scale * sims["repaired"]["hider_positions"].astype(np.float64)  # (S, T, nh, 2)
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
        # the predicted failure hardest for the repaired seekers (failures come first in labels())
        default = int(np.argmax(ctx.simulations["repaired"]["cost"]))
        arena_box = (-scale * meta["arena_width_m"] / 2, scale * meta["arena_width_m"] / 2,
                     -scale * meta["arena_height_m"] / 2, scale * meta["arena_height_m"] / 2)
        starts = {p: [plan_start(np.concatenate([seekers[p], hiders[k]], axis=1), arena_box,
                                 REFERENCE_SPEED_LIMIT, TIME_STEP)
                      for k in range(len(labels))] for p in SEEKERS_CHOICES}
        initial_poses = np.stack([np.stack([run["initial_poses"] for run in starts[p]])
                                  for p in SEEKERS_CHOICES])    # (choice, scenario, 3, robots)
        path_starts = []
        for k in range(len(labels)):
            p0 = np.concatenate([seekers["repaired"][0], hiders[k, 0]])
            d = np.linalg.norm(p0[:, None] - p0[None], axis=-1) + np.eye(len(p0)) * 1e9
            path_starts.append(float(d.min()))
        config = {
            "task": ctx.task.name, "run_id": ctx.summary["run_id"],
            "n_seekers": int(meta["n_seekers"]), "n_hiders": int(meta["n_hiders"]),
            "robots": "0..n_seekers-1 seekers, then the hiders",
            "scenarios": len(labels), "predicted_failures": ctx.scenarios,
            "prior_scenarios": ctx.prior_scenarios,
            "scenario_labels": [{"scenario": s, "kind": kind, "index": index}
                                for s, kind, index in labels],
            "scenario_kinds": {SCENARIO_KINDS[0]: "a row of failures.parquet",
                               SCENARIO_KINDS[1]: "a row of prior_sample.parquet"},
            "default_scenario": default, "default_seekers": "repaired",
            "seekers_choices": list(SEEKERS_CHOICES),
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
                           "barrier_gain": 100.0, "wheel_speed_fraction": 0.95},
            "start": {
                "initial_poses_file": INITIAL_POSES_FILE,
                "initial_poses": "(seekers choice, scenario, 3, robots): x, y, heading the "
                                 "Robotarium drives the robots to before main.py runs",
                "separation_m": START_SEPARATION, "box_m": [float(b) for b in arena_box],
                "lead_in": "from the initial poses straight to the paths' starts at "
                           "reference_speed_limit_mps in lead_in_move_s, held for "
                           "lead_in_settle_s; then the game's time 0",
                "lead_in_settle_s": LEAD_IN_SETTLE_S,
                "lead_in_move_s": {p: [r["lead_in_move_s"] for r in starts[p]] for p in starts},
                "lead_in_iterations": {p: [r["lead_in_iterations"] for r in starts[p]]
                                       for p in starts},
                "longest_lead_in_m": {p: [r["longest_lead_in_m"] for r in starts[p]]
                                      for p in starts},
                "min_separation_m": {p: [r["min_separation_m"] for r in starts[p]]
                                     for p in starts},
            },
            "sensing_radius_task_m": float(meta["sensing_radius_m"]),
            "min_path_start_separation_m": path_starts,
            "failure_level": float(ctx.task.failure_level),
            "predicted": {p: {"cost": sims[p]["cost"].tolist(),
                              "escaped": sims[p]["escaped"].tolist()}
                          for p in SEEKERS_CHOICES},
            "poses_file": "poses_{seekers}_scenario{scenario}.npy",
            "lead_in_poses_file": "leadin_{seekers}_scenario{scenario}.npy",
        }
        arrays = {"time.npy": times, "seekers_repaired.npy": seekers["repaired"],
                  "seekers_nominal.npy": seekers["nominal"], "hiders.npy": hiders,
                  INITIAL_POSES_FILE: initial_poses}
        return {"config": config, "arrays": arrays}

    def write_files(self, ctx: BundleContext, folder: Path) -> list[BundleFile]:
        plan = self.plan(ctx)
        shutil.copyfile(MAIN_TEMPLATE, folder / "main.py")
        for name, values in plan["arrays"].items():
            np.save(folder / name, np.ascontiguousarray(values, np.float64), allow_pickle=False)
        (folder / CONFIG_FILE).write_text(json.dumps(plan["config"], indent=2) + "\n")
        c = plan["config"]
        ns, nh, T = c["n_seekers"], c["n_hiders"], len(plan["arrays"]["time.npy"])
        n, prior, total = c["predicted_failures"], c["prior_scenarios"], c["scenarios"]
        return [
            BundleFile("main.py", "the Robotarium script (numpy + rps only): drives seekers and "
                       "hiders along their paths, saves the measured poses"),
            BundleFile(CONFIG_FILE, "frame transform, time scaling, speeds, controller settings, "
                       "each scenario's kind and index, the default scenario and both seeker "
                       "choices' predicted outcomes, read by main.py"),
            BundleFile("time.npy", f"({T},) Robotarium time of each path sample, s"),
            BundleFile("seekers_repaired.npy", f"({T}, {ns}, 2) repaired seeker paths, Robotarium "
                       "frame, m"),
            BundleFile("seekers_nominal.npy", f"({T}, {ns}, 2) nominal (initial) seeker paths, "
                       "Robotarium frame, m"),
            BundleFile("hiders.npy", f"({total}, {T}, {nh}, 2) hider paths of every scenario "
                       f"({n} predicted failures, then {prior} prior sample), Robotarium frame, m"),
            BundleFile(INITIAL_POSES_FILE, f"({len(SEEKERS_CHOICES)}, {total}, 3, {ns + nh}) "
                       "initial x (m), y (m), heading (rad) of each seekers choice (repaired, "
                       "nominal) and scenario, Robotarium frame"),
        ]

    def readme(self, ctx: BundleContext) -> str:
        """The lab's section of README.md: what to upload and run, what comes back, the analysis."""
        c = self.plan(ctx)["config"]
        pred, st = c["predicted"], c["start"]
        lead = {p: [f"{n} ({n * TIME_STEP:.1f} s)" for n in st["lead_in_iterations"][p]]
                for p in SEEKERS_CHOICES}
        rows = "\n".join(
            f"| {k} | {lab['kind']} | {lab['index']} | {pred['repaired']['cost'][k]:.3f} | "
            f"{pred['repaired']['escaped'][k]} | "
            f"{pred['nominal']['cost'][k]:.3f} | {pred['nominal']['escaped'][k]} | "
            f"{c['min_path_start_separation_m'][k]:.2f} | {lead['repaired'][k]} | "
            f"{lead['nominal'][k]} |" for k, lab in enumerate(c["scenario_labels"]))
        t, s, k0 = c["time"], c["speed"], c["default_scenario"]
        n, prior = c["predicted_failures"], c["prior_scenarios"]
        return f"""
## On the Robotarium

One Robotarium experiment drives {c['n_seekers']} seekers (robots 0..{c['n_seekers'] - 1}) and
{c['n_hiders']} hiders (robots {c['n_seekers']}..{c['n_seekers'] + c['n_hiders'] - 1}) of one
scenario along their paths, with either the repaired or the nominal seekers.

Scenarios: ids 0 to {n - 1} are the predicted failure scenarios (kind `{SCENARIO_KINDS[0]}`, rows
of `failures.parquet`), ids {n} to {n + prior - 1} the fixed test set of {prior} i.i.d. prior
scenarios (kind `{SCENARIO_KINDS[1]}`, rows of `prior_sample.parquet`; `robotarium.json` →
`scenario_labels`). For the comparison of the two policies, run both seeker choices on every
scenario: the prior sample gives unbiased hardware failure rates, the predicted failures show
whether the repair holds where the nominal seekers were predicted to fail.

Step by step:

1. Pick the run: set the constants at the top of `main.py`, `SEEKERS = "repaired"` or
   `"nominal"` and `SCENARIO = None` (the default scenario {k0}, the predicted failure hardest for
   the repaired seekers) or a scenario id from the table below. Start with the repaired seekers on
   scenario {k0}, then the nominal seekers on the same scenario.
2. Optionally try it in the Robotarium's simulator first: `python main.py --seekers nominal
   --scenario {k0}` (`--no-figure` runs it headless). The current simulator
   (github.com/robotarium/robotarium_python_simulator) runs the testbed's start-up too; PyPI's
   robotarium-python-simulator 0.0.0 places the robots at their initial poses at once and cannot
   draw its figure with current matplotlib. It ends with the simulator's verdict.
3. Submit `main.py` with `robotarium.json`, `time.npy`, `seekers_repaired.npy`,
   `seekers_nominal.npy`, `hiders.npy` and `{INITIAL_POSES_FILE}` as one experiment.
4. On the testbed the run has three parts:
   - start-up, the Robotarium's own: it drives the robots from their chargers to the run's
     initial poses, `{INITIAL_POSES_FILE}[choice, scenario]` (choice 0 repaired, 1 nominal; x, y
     in m, heading in rad). They are the paths' first points, moved where needed so that every
     two robots are at least {st['separation_m']} m apart inside the scaled arena: far enough
     for the start-up's barrier certificate to let every robot pass, park and turn. Each faces
     its lead-in or, if it has none, its path's first move.
   - lead-in, `main.py`'s first part: every robot drives straight from its initial pose to its
     path's first point at up to {s['reference_speed_limit_mps']} m/s, which the reference
     reaches in `lead_in_move_s` (robotarium.json) and then holds for {st['lead_in_settle_s']} s;
     the iterations are in the table. Two path starts closer than the barrier certificate allows
     are reached as closely as it allows; the game then catches up.
   - the game: {t['iterations']} iterations ({t['duration_s']:.1f} s) along the paths with a
     unicycle position controller behind the Robotarium's barrier certificates (boundary
     included).
5. What comes back from the run (next to `main.py`):
   - `poses_<seekers>_scenario<k>.npy`: the game's measured poses, (iterations + 1, 3, robots):
     x, y, heading per iteration, every {t['robotarium_time_step_s']} s, row 0 at the game's time 0;
   - `poses_<seekers>_scenario<k>.txt`: the same as CSV text (time_s, then x, y, theta of each
     robot);
   - `leadin_<seekers>_scenario<k>.npy`: the lead-in's measured poses, (lead-in iterations + 1,
     3, robots), its last row the game's row 0; only for a run with a lead-in;
   - the Robotarium's own record of the experiment (its log and video).
6. Analyse each run on a machine with this project:
   `make robotarium-analyze BUNDLE=<this folder> POSES=<folder of the run>/poses_repaired_scenario{k0}.npy`
   prints the scenario's kind and index, the search cost J and the hiders that escaped, from the
   measured seekers against the planned hiders and against the measured hiders, next to the
   simulation's prediction, and the tracking error; add `ARGS="--json result.json"` to keep it
   as JSON. The poses file's name tells it the seekers and the scenario.
7. Give several poses files (`POSES="run1/poses_repaired_scenario{n}.npy run2/..."`) for the
   summary: per scenario kind and seeker choice, the hardware failure rate (a failure: J >
   {c['failure_level']:g}, some hider escaped; measured seekers against measured hiders) with a
   95% Clopper-Pearson interval, next to the predicted rate on the same scenarios. Runs that
   stopped before the game's end are named and left out of the rates.

Frames: p_robotarium = {c['frame']['scale']:.4f} * p_task (the arena scaled to stay
{c['frame']['margin_m']} m inside the testbed); t_robotarium = {t['time_scale']} * t_game. The fastest
path waypoint then moves at {s['max_waypoint_speed_mps']:.3f} m/s (unscaled
{s['max_waypoint_speed_unscaled_mps']:.3f} m/s), below {s['reference_speed_limit_mps']} m/s, so the
controller has the rest of the robots' {s['max_linear_velocity_mps']} m/s to correct errors.

The simulation's prediction of each scenario (J > {c['failure_level']:g}: a failure), the closest
two path starts (repaired seekers and the hiders), and the lead-in's iterations:

| scenario | kind | index | repaired J | repaired escaped | nominal J | nominal escaped | closest path start, m | lead-in, repaired | lead-in, nominal |
| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |
{rows}
"""
