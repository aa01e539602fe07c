"""Where a search3v5 run starts on the Robotarium, and the lead-in from there to the paths' starts.

The current Robotarium drives every robot to the script's initial conditions with its own pose
controller and barrier certificate before the script's first line runs; robots parked closer
than that barrier's reach cannot turn in place, and the start-up never ends. So the initial
poses are the paths' first points, spread at least START_SEPARATION apart, and main.py drives a
straight lead-in from each initial pose to its path's first point before the game clock starts.
"""

from __future__ import annotations

import math

import numpy as np

from hardware_export.parquet import BundleError

# The start-up's barrier keeps the points 0.05 m ahead of two robots 0.25 m apart: robots 0.35 m
# apart turn freely at any heading, and 0.6 m leaves a robot still driving in room to pass between
# two that are already parked (tests/test_robotarium_startup.py drives the start-up).
START_SEPARATION = 0.6         # m between any two initial positions
SPREAD_GRID_STEP = 0.05        # m, the grid on which a displaced initial position is sought
LEAD_IN_SETTLE_S = 3.0         # s the lead-in holds the path starts for the feedback to settle
MOVED = 0.01                   # m: a path (or a lead-in) shorter than this does not move


def spread_starts(points: np.ndarray, box: tuple[float, float, float, float],
                  min_distance: float = START_SEPARATION,
                  grid_step: float = SPREAD_GRID_STEP) -> np.ndarray:
    """(robots, 2) positions at least min_distance apart inside box (x_lo, x_hi, y_lo, y_hi).

    Robots are placed in index order: one that is min_distance from every robot placed before it
    stays at its point, any other goes to the nearest grid point that is."""
    points = np.asarray(points, float)
    x_lo, x_hi, y_lo, y_hi = box
    xs = np.arange(x_lo, x_hi + 1e-9, grid_step)
    ys = np.arange(y_lo, y_hi + 1e-9, grid_step)
    grid = np.clip(np.stack(np.meshgrid(xs, ys), -1).reshape(-1, 2), [x_lo, y_lo], [x_hi, y_hi])
    placed: list[np.ndarray] = []
    for i, p in enumerate(points):
        p = np.clip(p, [x_lo, y_lo], [x_hi, y_hi])
        if placed and np.min(np.linalg.norm(np.array(placed) - p, axis=1)) < min_distance:
            free = np.all(np.linalg.norm(grid[:, None] - np.array(placed)[None], axis=-1)
                          >= min_distance, axis=1)
            if not free.any():
                raise BundleError(f"initial_poses.npy: no room for robot {i} {min_distance} m "
                                  f"from the others inside {list(box)}")
            candidates = grid[free]
            p = candidates[np.argmin(np.linalg.norm(candidates - p, axis=1))]
        placed.append(p)
    return np.array(placed)


def first_move_headings(paths: np.ndarray) -> np.ndarray:
    """(robots,) heading of each path's first move of more than MOVED; 0 for a path that stays."""
    heading = np.zeros(paths.shape[1])
    for a in range(paths.shape[1]):
        d = paths[:, a] - paths[0, a]
        moved = np.nonzero(np.linalg.norm(d, axis=1) > MOVED)[0]
        if moved.size:
            heading[a] = math.atan2(d[moved[0], 1], d[moved[0], 0])
    return heading


def plan_start(paths: np.ndarray, box: tuple[float, float, float, float], speed: float,
               time_step: float, min_distance: float = START_SEPARATION) -> dict[str, object]:
    """The initial poses of one run (paths: (T, robots, 2)) and its lead-in to the path starts.

    A robot whose initial position is its path's start faces the path's first move; a displaced
    one faces its path's start, which the lead-in reference reaches at `speed` in lead_in_move_s
    and then holds for LEAD_IN_SETTLE_S. A run with nothing displaced has no lead-in."""
    starts = np.asarray(paths[0], float)
    initial = spread_starts(starts, box, min_distance)
    offset = starts - initial
    distance = np.linalg.norm(offset, axis=1)
    heading = np.where(distance > MOVED, np.arctan2(offset[:, 1], offset[:, 0]),
                       first_move_headings(paths))
    longest = float(distance.max())
    move_s = longest / speed if longest > MOVED else 0.0
    iterations = int(math.ceil((move_s + LEAD_IN_SETTLE_S) / time_step)) if move_s else 0
    return {"initial_poses": np.vstack([initial.T, heading]), "lead_in_move_s": move_s,
            "lead_in_iterations": iterations, "min_separation_m": _closest(initial),
            "longest_lead_in_m": longest}


def _closest(points: np.ndarray) -> float:
    d = np.linalg.norm(points[:, None] - points[None], axis=-1) + np.eye(len(points)) * 1e9
    return float(d.min())
