"""The current Robotarium's start-up reaches every initial pose of a search3v5 bundle in time.

The current Robotarium simulator (github.com/robotarium/robotarium_python_simulator 2.x) drives
the robots from their chargers to a script's initial conditions before the script runs, and an
experiment whose poses it cannot reach consistently is rejected. These tests drive that start-up
with the older rps package pinned in requirements.lock: its hybrid pose controller, unicycle
barrier certificate and at_pose check, set as the current start-up sets its own, unicycle
kinematics every 0.033 s under the wheel-speed limit, from a charger draw like the simulator's,
and its way out of deadlocks: a robot that has moved less than 0.1 m in 5 s while still
commanded to move heads for a random point within 0.25 m until it has moved 0.1 m.
"""

import math
import random

import numpy as np
import pytest
from bundle_helpers import TINY_SEARCH_PRIOR, tiny_search_bundle

from hardware_export import load_bundle
from hardware_export.robotarium_start import START_SEPARATION

pytest.importorskip("rps.robotarium", reason="the Robotarium simulator (robotarium-python-"
                    "simulator in requirements.lock) is not installed")
from rps.utilities.barrier_certificates import create_unicycle_barrier_certificate  # noqa: E402
from rps.utilities.controllers import create_hybrid_unicycle_pose_controller  # noqa: E402
from rps.utilities.misc import at_pose  # noqa: E402

# The current simulator's robot and testbed.
TIME_STEP = 0.033                    # s per iteration
ARENA = (3.2, 2.0)                   # m, width and height of the testbed
ROBOT_DIAMETER = 0.11                # m
WHEEL_RADIUS, BASE_LENGTH = 0.016, 0.11   # m
MAX_WHEEL_SPEED = 0.2 / WHEEL_RADIUS      # rad/s
CHARGERS_PER_SIDE = 11               # evenly spaced along the bottom and the top edge
# Its start-up's settings: points 0.05 m ahead of the robots kept 0.15 + 2 * 0.05 m apart; the
# older barrier adds one projection distance to its safety radius, so 0.20 gives the same 0.25 m.
PROJECTION_DISTANCE = 0.05
BARRIER = {"barrier_gain": 100, "safety_radius": 0.20, "projection_distance": PROJECTION_DISTANCE}
POINT_SEPARATION = 0.25              # m between the points ahead of two robots
CONTROLLER = {"linear_velocity_gain": 0.8, "angular_velocity_limit": math.pi / 3,
              "velocity_magnitude_limit": 0.15, "position_error": 0.05, "position_epsilon": 0.03,
              "rotation_error": 0.1}
AT_POSE = {"position_error": 0.05, "rotation_error": 0.2}
DEADLOCK_STEPS = 150                 # iterations (5 s) of too little progress: a deadlock
DEADLOCK_PROGRESS = 0.1              # m of progress that ends (or avoids) a deadlock
DEADLOCK_WAYPOINT_REACH = 0.25       # m: a way-out waypoint lies within this of the robot
STILL_COMMAND = 0.1                  # a robot commanded less than this (norm of v, w) is parked
ARRIVAL_LIMIT_S = 60.0               # of testbed time, for the start-up of every run


def charger_poses(n: int, rng: random.Random) -> np.ndarray:
    """(3, n) robots on n of the chargers drawn at random, as the current simulator starts them:
    bottom and top edge less half a robot, facing into the arena."""
    half_w, half_h = (ARENA[0] - ROBOT_DIAMETER) / 2, (ARENA[1] - ROBOT_DIAMETER) / 2
    slots = [(x, y, math.pi / 2 if y < 0 else -math.pi / 2)
             for x in np.linspace(-half_w, half_w, CHARGERS_PER_SIDE) for y in (-half_h, half_h)]
    return np.array(rng.sample(slots, n), float).T


def limit_wheels(dxu: np.ndarray) -> np.ndarray:
    """Each wheel's speed clipped to its limit, as the simulator does before it integrates."""
    left = (2 * dxu[0] - BASE_LENGTH * dxu[1]) / (2 * WHEEL_RADIUS)
    right = (2 * dxu[0] + BASE_LENGTH * dxu[1]) / (2 * WHEEL_RADIUS)
    left, right = np.clip(left, -MAX_WHEEL_SPEED, MAX_WHEEL_SPEED), np.clip(right, -MAX_WHEEL_SPEED,
                                                                            MAX_WHEEL_SPEED)
    return np.vstack([WHEEL_RADIUS / 2 * (left + right),
                      WHEEL_RADIUS / BASE_LENGTH * (right - left)])


def unicycle_step(x: np.ndarray, dxu: np.ndarray) -> np.ndarray:
    """The poses one TIME_STEP later, headings wrapped to [-pi, pi]."""
    heading = x[2] + TIME_STEP * dxu[1]
    return np.vstack([x[0] + TIME_STEP * dxu[0] * np.cos(x[2]),
                      x[1] + TIME_STEP * dxu[0] * np.sin(x[2]),
                      np.arctan2(np.sin(heading), np.cos(heading))])


def way_out(x: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """(3,) a random pose within DEADLOCK_WAYPOINT_REACH of pose x, inside the testbed."""
    half_w, half_h = ARENA[0] / 2, ARENA[1] / 2
    xy = x[:2] + rng.uniform(-DEADLOCK_WAYPOINT_REACH, DEADLOCK_WAYPOINT_REACH, 2)
    return np.array([np.clip(xy[0], -half_w, half_w), np.clip(xy[1], -half_h, half_h),
                     rng.uniform(-math.pi, math.pi)])


def start_up(start: np.ndarray, goal: np.ndarray, limit_s: float,
             seed: int = 0) -> tuple[float | None, np.ndarray]:
    """Drive from start to goal (3, n) like the current start-up: (seconds to arrive or None,
    final poses); seed draws the deadlock way-out waypoints."""
    controller = create_hybrid_unicycle_pose_controller(**CONTROLLER)
    barrier = create_unicycle_barrier_certificate(**BARRIER)
    rng = np.random.default_rng(seed)
    x = np.array(start, float)
    n = x.shape[1]
    progress_at, progress_from = np.zeros(n, int), x.copy()   # last progress: step and pose
    waypoint = np.full((3, n), np.nan)                        # nan: heading for its goal
    for k in range(int(limit_s / TIME_STEP) + 1):
        arrived = at_pose(x, goal, **AT_POSE)[0]
        if arrived.size == n:
            return k * TIME_STEP, x
        dxu = controller(x, goal)
        for i in sorted(set(range(n)) - set(arrived)):
            one = x[:, [i]]
            moved = np.linalg.norm(x[:2, i] - progress_from[:2, i])
            stuck = k - progress_at[i] > DEADLOCK_STEPS
            if not np.isnan(waypoint[0, i]):
                dxu[:, i] = controller(one, waypoint[:, [i]])[:, 0]
                if moved > DEADLOCK_PROGRESS:
                    waypoint[:, i] = np.nan
                elif stuck:
                    waypoint[:, i], progress_at[i] = way_out(x[:, i], rng), k
            elif stuck and moved < DEADLOCK_PROGRESS:
                waypoint[:, i], progress_at[i] = way_out(x[:, i], rng), k
            elif moved > DEADLOCK_PROGRESS or \
                    np.linalg.norm(controller(one, goal[:, [i]])) <= STILL_COMMAND:
                progress_at[i], progress_from[:, i] = k, x[:, i]
        x = unicycle_step(x, limit_wheels(barrier(dxu, x)))
    return None, x


@pytest.fixture(scope="module")
def bundle():
    return load_bundle(tiny_search_bundle()[1])


def test_every_run_of_the_bundle_gets_through_the_start_up(bundle):
    config = bundle.json("robotarium.json")
    initial = bundle.array(config["start"]["initial_poses_file"])
    # every scenario main.py can run: the predicted failures and the prior sample
    n_fail, n_prior = bundle.manifest["scenarios"], bundle.manifest["prior_scenarios"]
    assert n_prior == TINY_SEARCH_PRIOR and config["scenarios"] == n_fail + n_prior
    assert initial.shape == (2, n_fail + n_prior, 3, 8)
    arrivals, late = {}, []
    for c, seekers in enumerate(config["seekers_choices"]):
        for k in range(config["scenarios"]):
            goal = initial[c, k]
            start = charger_poses(goal.shape[1], random.Random(1000 * c + k))
            seconds, x = start_up(start, goal, ARRIVAL_LIMIT_S, seed=1000 * c + k)
            arrivals[(seekers, k)] = seconds
            if seconds is None:
                missing = sorted(set(range(goal.shape[1])) - set(at_pose(x, goal, **AT_POSE)[0]))
                late.append(f"{seekers} scenario {k}: robots {missing} not at their poses")
    assert not late, f"not through the start-up in {ARRIVAL_LIMIT_S} s: {late}; {arrivals}"


def test_initial_poses_are_spread_and_face_their_lead_in_or_first_move(bundle):
    config = bundle.json("robotarium.json")
    initial = bundle.array(config["start"]["initial_poses_file"])
    hiders = bundle.array("hiders.npy")
    x_lo, x_hi, y_lo, y_hi = config["start"]["box_m"]
    for c, seekers in enumerate(config["seekers_choices"]):
        paths_of = bundle.array(f"seekers_{seekers}.npy")
        for k in range(config["scenarios"]):
            poses, paths = initial[c, k], np.concatenate([paths_of, hiders[k]], axis=1)
            xy = poses[:2].T
            gaps = np.linalg.norm(xy[:, None] - xy[None], axis=-1) + np.eye(len(xy)) * 1e9
            assert gaps.min() >= START_SEPARATION - 1e-9
            assert np.all((xy[:, 0] >= x_lo) & (xy[:, 0] <= x_hi) &
                          (xy[:, 1] >= y_lo) & (xy[:, 1] <= y_hi))
            lead = paths[0] - xy
            moved = np.linalg.norm(lead, axis=1) > 0.01
            toward = np.arctan2(lead[:, 1], lead[:, 0])
            np.testing.assert_allclose(np.cos(poses[2][moved] - toward[moved]), 1.0, atol=1e-9)
            # the lead-in is long enough to reach the path starts at the reference speed limit
            longest = np.linalg.norm(lead, axis=1).max()
            limit = config["speed"]["reference_speed_limit_mps"]
            move_s = config["start"]["lead_in_move_s"][seekers][k]
            assert move_s == pytest.approx(longest / limit if moved.any() else 0.0)
            assert config["start"]["lead_in_iterations"][seekers][k] * TIME_STEP >= move_s


@pytest.mark.parametrize("separation, turns", [(0.25, False), (START_SEPARATION, True)])
def test_the_start_up_barrier_blocks_turning_only_between_close_robots(separation, turns):
    """Two robots parked side by side that must turn to face each other: at 0.25 m the
    barrier stops the turn (the start-up never ends), at START_SEPARATION it does not."""
    goal = np.array([[0.0, separation], [0.0, 0.0], [0.0, math.pi]])
    start = goal.copy()
    start[2] = [math.pi / 2, math.pi / 2]         # both face away, 90 degrees off
    seconds, x = start_up(start, goal, 10.0)
    assert (seconds is not None) == turns, (seconds, x)
    points = x[:2] + PROJECTION_DISTANCE * np.vstack([np.cos(x[2]), np.sin(x[2])])
    # held apart to within the barrier's solver tolerance (cvxopt at 1e-2 relative)
    assert np.linalg.norm(points[:, 0] - points[:, 1]) >= POINT_SEPARATION - 0.02
