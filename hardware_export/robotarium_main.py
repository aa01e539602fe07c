"""RADIUM search3v5 on the Robotarium: seekers and hiders drive their bundled paths.

Shipped as main.py in a Robotarium bundle (hardware_export/robotarium.py writes it). It needs
only numpy and the Robotarium's `rps` package, and reads robotarium.json, time.npy,
seekers_<repaired|nominal>.npy, hiders.npy and initial_poses.npy from its own folder. Robots
0..ns-1 are the seekers, the rest the hiders of one scenario: a predicted failure or one of the
fixed prior sample (robotarium.json's scenario_labels say which). The Robotarium first drives
them to the run's initial poses (spread apart so that its own start-up reaches them); a lead-in
then takes each robot straight to its path's start, and the game follows. Each iteration of
both: a unicycle position controller (reference feed-forward + proportional feedback, mapped to
unicycle commands through the Robotarium's near-identity diffeomorphism), the Robotarium's
unicycle barrier certificates with the arena boundary, and wheel-speed limits. The game's
measured poses are saved as .npy (and CSV text) like the Robotarium's data-saving example, the
lead-in's as .npy. Works with the older Robotarium API (call_at_scripts_end) and the current one
(keyword-only constructor, debug()).

    python main.py [--seekers repaired|nominal] [--scenario K] [--iterations N] [--out-dir DIR]

--iterations counts the game's iterations; the lead-in always runs in full.
"""

import argparse
import json
import os
import sys

import numpy as np
import rps.robotarium as robotarium
from rps.utilities import barrier_certificates, transformations

SEEKERS = "repaired"   # "repaired" or "nominal": which seeker paths to drive
SCENARIO = None        # None: robotarium.json's default scenario; else a scenario id (hiders.npy row)
ITERATIONS = None      # None: the whole path (robotarium.json); a smaller number stops early
SHOW_FIGURE = True     # the Robotarium's own figure; --no-figure turns it off (headless)

HERE = os.path.dirname(os.path.abspath(__file__))


def bundle_file(name):
    """The bundle file `name`, next to main.py or in the working directory."""
    for folder in (HERE, os.getcwd()):
        path = os.path.join(folder, name)
        if os.path.exists(path):
            return path
    raise SystemExit(f"error: {name}: not next to main.py nor in {os.getcwd()}")


def load_plan(seekers, scenario):
    """One run's settings, paths (T, robots, 2), initial poses (3, robots) and lead-in."""
    with open(bundle_file("robotarium.json")) as f:
        config = json.load(f)
    if seekers not in config["seekers_choices"]:
        raise SystemExit(f"error: --seekers must be one of {config['seekers_choices']}, "
                         f"got {seekers!r}")
    scenario = config["default_scenario"] if scenario is None else int(scenario)
    hiders = np.load(bundle_file("hiders.npy"), allow_pickle=False)
    if not 0 <= scenario < hiders.shape[0]:
        raise SystemExit(f"error: --scenario must be in 0..{hiders.shape[0] - 1}, got {scenario}")
    paths = np.concatenate([np.load(bundle_file(f"seekers_{seekers}.npy"), allow_pickle=False),
                            hiders[scenario]], axis=1)        # (T, robots, 2), Robotarium frame
    times = np.load(bundle_file("time.npy"), allow_pickle=False)
    start = config["start"]
    initial = np.load(bundle_file(start["initial_poses_file"]), allow_pickle=False)
    initial = np.array(initial[config["seekers_choices"].index(seekers), scenario], float)  # (3, n)
    lead_in = (int(start["lead_in_iterations"][seekers][scenario]),
               float(start["lead_in_move_s"][seekers][scenario]))
    return config, scenario, times, paths, initial, lead_in


def reference(times, paths, t):
    """(2, robots) path positions at time t, linear between samples, held after the end."""
    i = int(np.clip(np.searchsorted(times, t, side="right") - 1, 0, len(times) - 2))
    w = float(np.clip((t - times[i]) / (times[i + 1] - times[i]), 0.0, 1.0))
    return ((1 - w) * paths[i] + w * paths[i + 1]).T


def lead_in_reference(initial, paths, move_s, t):
    """(2, robots) lead-in positions at time t: straight from the initial positions to the
    paths' starts in move_s seconds, then held there."""
    w = 1.0 if move_s <= 0 else min(1.0, t / move_s)
    return ((1 - w) * initial[:2].T + w * paths[0]).T


def run_reference(times, paths, initial, lead_in, dt):
    """Target positions (2, robots) at iteration k: the lead-in's for k < lead-in iterations,
    then the paths' at game time (k - lead-in iterations) * dt."""
    iterations, move_s = lead_in

    def target(k):
        if k < iterations:
            return lead_in_reference(initial, paths, move_s, k * dt)
        return reference(times, paths, (k - iterations) * dt)
    return target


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

    config, scenario, times, paths, initial, lead_in = load_plan(args.seekers, args.scenario)
    settings = config["controller"]
    n = paths.shape[1]
    dt = float(config["time"]["robotarium_time_step_s"])
    iterations = int(config["time"]["iterations"]) if args.iterations is None else args.iterations
    r = make_robotarium(n, initial, SHOW_FIGURE and not args.no_figure)
    si_to_uni, _ = transformations.create_si_to_uni_mapping(
        projection_distance=float(settings["projection_distance_m"]))
    barrier = make_barrier(settings)
    gain, cap = float(settings["position_gain"]), float(settings["si_speed_limit_mps"])

    target_at = run_reference(times, paths, initial, lead_in, dt)
    total = lead_in[0] + iterations
    poses = np.zeros((total + 1, 3, n))
    for k in range(total):
        x = r.get_poses()
        poses[k] = x
        target = target_at(k)
        feed_forward = (target_at(k + 1) - target) / dt
        dxi = feed_forward + gain * (target - x[:2])
        norms = np.linalg.norm(dxi, axis=0)
        dxi = dxi * np.minimum(1.0, cap / np.maximum(norms, 1e-12))
        dxu = barrier(si_to_uni(dxi, x), x)
        dxu = limit_wheels(np.asarray(dxu, float), float(settings["wheel_speed_fraction"]))
        r.set_velocities(np.arange(n), dxu)
        r.step()
    poses[total] = r.get_poses()
    lead_in_poses, poses = poses[:lead_in[0] + 1], poses[lead_in[0]:]   # both hold the game's start

    os.makedirs(args.out_dir, exist_ok=True)
    if lead_in[0]:
        name = config["lead_in_poses_file"].format(seekers=args.seekers, scenario=scenario)
        np.save(os.path.join(args.out_dir, name), lead_in_poses)
    name = config["poses_file"].format(seekers=args.seekers, scenario=scenario)
    out = os.path.join(args.out_dir, name)
    np.save(out, poses)
    header = "time_s," + ",".join(f"{c}{i}" for i in range(n) for c in ("x", "y", "theta"))
    table = np.column_stack([np.arange(iterations + 1) * dt,
                             poses.transpose(0, 2, 1).reshape(iterations + 1, -1)])
    np.savetxt(out[:-4] + ".txt", table, delimiter=",", header=header, comments="")
    label = config["scenario_labels"][scenario]
    print(f"saved {out} ({iterations + 1} x 3 x {n}) after a {lead_in[0]}-iteration lead-in: "
          f"seekers {args.seekers}, scenario {scenario} ({label['kind']} {label['index']})")
    finish(r)
    return 0


if __name__ == "__main__":
    sys.exit(main())
