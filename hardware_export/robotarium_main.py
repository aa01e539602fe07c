"""RADIUM search3v5 on the Robotarium: seekers and hiders drive their bundled paths.

Shipped as main.py in a Robotarium bundle (hardware_export/robotarium.py writes it). It needs
only numpy and the Robotarium's `rps` package, and reads robotarium.json, time.npy,
seekers_<repaired|nominal>.npy and hiders.npy from its own folder. Robots 0..ns-1 are the
seekers, the rest the hiders of one failure scenario. Each iteration: a unicycle position
controller (path feed-forward + proportional feedback, mapped to unicycle commands through the
Robotarium's near-identity diffeomorphism), the Robotarium's unicycle barrier certificates with
the arena boundary, and wheel-speed limits. The measured poses are saved as .npy (and CSV text)
like the Robotarium's data-saving example. Works with the older Robotarium API
(call_at_scripts_end) and the current one (keyword-only constructor, debug()).

    python main.py [--seekers repaired|nominal] [--scenario K] [--iterations N] [--out-dir DIR]
"""

import argparse
import json
import os
import sys

import numpy as np
import rps.robotarium as robotarium
from rps.utilities import barrier_certificates, transformations

SEEKERS = "repaired"   # "repaired" or "nominal": which seeker paths to drive
SCENARIO = None        # None: robotarium.json's default scenario; else an index into hiders.npy
ITERATIONS = None      # None: the whole path (robotarium.json); a smaller number stops early
SHOW_FIGURE = True     # the Robotarium's own figure; --no-figure turns it off (headless)

HERE = os.path.dirname(os.path.abspath(__file__))


def bundle_file(name):
    for folder in (HERE, os.getcwd()):
        path = os.path.join(folder, name)
        if os.path.exists(path):
            return path
    raise FileNotFoundError(f"{name}: not next to main.py nor in {os.getcwd()}")


def load_plan(seekers, scenario):
    with open(bundle_file("robotarium.json")) as f:
        config = json.load(f)
    if seekers not in config["seekers_choices"]:
        raise SystemExit(f"--seekers must be one of {config['seekers_choices']}, got {seekers!r}")
    scenario = config["default_scenario"] if scenario is None else int(scenario)
    hiders = np.load(bundle_file("hiders.npy"), allow_pickle=False)
    if not 0 <= scenario < hiders.shape[0]:
        raise SystemExit(f"--scenario must be in 0..{hiders.shape[0] - 1}, got {scenario}")
    paths = np.concatenate([np.load(bundle_file(f"seekers_{seekers}.npy"), allow_pickle=False),
                            hiders[scenario]], axis=1)        # (T, robots, 2), Robotarium frame
    times = np.load(bundle_file("time.npy"), allow_pickle=False)
    return config, scenario, times, paths


def reference(times, paths, t):
    """(2, robots) path positions at time t, linear between samples, held after the end."""
    i = int(np.clip(np.searchsorted(times, t, side="right") - 1, 0, len(times) - 2))
    w = float(np.clip((t - times[i]) / (times[i + 1] - times[i]), 0.0, 1.0))
    return ((1 - w) * paths[i] + w * paths[i + 1]).T


def separated(points, min_distance, rounds=200):
    """(robots, 2) points pushed apart until every pair is min_distance apart (kept in the arena)."""
    p = np.array(points, float)
    for _ in range(rounds):
        d = p[:, None] - p[None]
        dist = np.linalg.norm(d, axis=-1) + np.eye(len(p)) * 1e9
        if dist.min() >= min_distance:
            break
        push = np.where(dist < min_distance, (min_distance - dist) / 2 + 1e-3, 0.0)
        p += np.sum(d / dist[..., None] * push[..., None], axis=1)
        p = np.clip(p, [-1.4, -0.8], [1.4, 0.8])
    return p


def initial_poses(paths, min_distance):
    """(3, robots): each robot at its path's start (pushed apart where two starts are closer than
    min_distance: the controller then catches up with the path), facing its first move."""
    heading = np.zeros(paths.shape[1])
    for a in range(paths.shape[1]):
        d = paths[:, a] - paths[0, a]
        moved = np.nonzero(np.linalg.norm(d, axis=1) > 0.01)[0]
        if moved.size:
            heading[a] = np.arctan2(d[moved[0], 1], d[moved[0], 0])
    return np.vstack([separated(paths[0], min_distance).T, heading])


def make_robotarium(n, poses, show_figure):
    # Keyword arguments only: the current Robotarium's constructor accepts nothing else, and the
    # older one takes the same names.
    return robotarium.Robotarium(number_of_robots=n, show_figure=show_figure,
                                 initial_conditions=poses, sim_in_real_time=show_figure)


def finish(r):
    """The Robotarium's end-of-script check: debug() (current) or call_at_scripts_end() (older)."""
    if hasattr(r, "debug"):
        r.debug()
    else:
        r.call_at_scripts_end()


def make_barrier(settings):
    # current name, then the older one; both keep every robot inside the boundary too
    make = getattr(barrier_certificates, "create_uni_barrier_certificate_with_boundary", None) or \
        getattr(barrier_certificates, "create_unicycle_barrier_certificate_with_boundary")
    return make(barrier_gain=float(settings["barrier_gain"]),
                safety_radius=float(settings["safety_radius_m"]),
                projection_distance=float(settings["projection_distance_m"]),
                boundary_points=np.array([-1.6, 1.6, -1.0, 1.0]))


def limit_wheels(dxu, fraction, wheel_radius=0.016, base_length=0.105, max_speed=0.2):
    """Scale each robot's (v, w) down, keeping its curvature, until both wheels are in limits."""
    wheels = np.vstack([(2 * dxu[0] - base_length * dxu[1]), (2 * dxu[0] + base_length * dxu[1])])
    wheels /= 2 * wheel_radius
    limit = fraction * max_speed / wheel_radius
    worst = np.max(np.abs(wheels), axis=0)
    factor = np.where(worst > limit, limit / np.maximum(worst, 1e-12), 1.0)
    return dxu * factor


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seekers", default=SEEKERS, help="repaired | nominal")
    parser.add_argument("--scenario", type=int, default=SCENARIO)
    parser.add_argument("--iterations", type=int, default=ITERATIONS)
    parser.add_argument("--out-dir", default=".", help="where the poses are saved")
    parser.add_argument("--no-figure", action="store_true", help="headless (no Robotarium figure)")
    args = parser.parse_args(argv)

    config, scenario, times, paths = load_plan(args.seekers, args.scenario)
    settings = config["controller"]
    n = paths.shape[1]
    dt = float(config["time"]["robotarium_time_step_s"])
    iterations = int(config["time"]["iterations"]) if args.iterations is None else args.iterations
    start = initial_poses(paths, float(settings["start_separation_m"]))
    r = make_robotarium(n, start, SHOW_FIGURE and not args.no_figure)
    si_to_uni, _ = transformations.create_si_to_uni_mapping(
        projection_distance=float(settings["projection_distance_m"]))
    barrier = make_barrier(settings)
    gain, cap = float(settings["position_gain"]), float(settings["si_speed_limit_mps"])

    poses = np.zeros((iterations + 1, 3, n))
    for k in range(iterations):
        x = r.get_poses()
        poses[k] = x
        t = k * dt
        target = reference(times, paths, t)
        feed_forward = (reference(times, paths, t + dt) - target) / dt
        dxi = feed_forward + gain * (target - x[:2])
        norms = np.linalg.norm(dxi, axis=0)
        dxi = dxi * np.minimum(1.0, cap / np.maximum(norms, 1e-12))
        dxu = barrier(si_to_uni(dxi, x), x)
        dxu = limit_wheels(np.asarray(dxu, float), float(settings["wheel_speed_fraction"]))
        r.set_velocities(np.arange(n), dxu)
        r.step()
    poses[iterations] = r.get_poses()

    name = config["poses_file"].format(seekers=args.seekers, scenario=scenario)
    os.makedirs(args.out_dir, exist_ok=True)
    out = os.path.join(args.out_dir, name)
    np.save(out, poses)
    header = "time_s," + ",".join(f"{c}{i}" for i in range(n) for c in ("x", "y", "theta"))
    table = np.column_stack([np.arange(iterations + 1) * dt,
                             poses.transpose(0, 2, 1).reshape(iterations + 1, -1)])
    np.savetxt(out[:-4] + ".txt", table, delimiter=",", header=header, comments="")
    print(f"saved {out} ({iterations + 1} x 3 x {n}): seekers {args.seekers}, scenario {scenario}")
    finish(r)
    return 0


if __name__ == "__main__":
    sys.exit(main())
