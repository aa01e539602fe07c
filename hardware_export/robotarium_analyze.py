"""What happened on the Robotarium: the search cost and the escaped hiders from measured poses,
and over several runs the hardware failure rates next to the predicted ones.

Reads a search3v5 bundle and the poses files that main.py saved (poses_<seekers>_scenario<k>.npy,
(iterations + 1, 3, robots)), maps the measured positions back to the task frame and game time,
and evaluates the task's cost (envs.search.game) on the measured seekers against the scenario's
hider paths, and against the measured hiders, next to the simulation's prediction. Each run is
named by its scenario's kind (predicted failure or prior sample) and index; per kind and seeker
choice, the complete runs give a hardware failure rate (J > J*, measured seekers against
measured hiders) with a 95% Clopper-Pearson interval and the predicted rate on the same scenarios.

    python -m hardware_export.robotarium_analyze BUNDLE POSES [POSES ...] [--json OUT]
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path
from typing import Any

import numpy as np

from hardware_export.bundle import SCENARIO_KINDS, load_bundle
from hardware_export.parquet import BundleError
from hardware_export.robotarium import CONFIG_FILE, SEEKERS_CHOICES

CONFIDENCE = 0.95

_POSES_NAME = re.compile(r"poses_(?P<seekers>[a-z]+)_scenario(?P<scenario>\d+)\.npy$")


def _outcome(game, seekers: np.ndarray, hiders: np.ndarray) -> dict[str, Any]:
    """The task's cost and per-hider closest approach of one game; (T, agents, 2), task frame."""
    import jax.numpy as jnp

    from envs.search.game import hider_margins, separations
    from envs.smooth import softmax

    dist = separations(game, jnp.asarray(seekers, jnp.float32), jnp.asarray(hiders, jnp.float32))
    margins = hider_margins(game, dist)
    min_distance = np.asarray(jnp.min(dist, axis=(0, 2)), float)
    escaped = min_distance > game.sensing_radius
    return {"cost": float(softmax(margins, game.sharpness)),
            "hider_min_distance_m": min_distance.tolist(),
            "escaped_hiders": [int(i) for i in np.nonzero(escaped)[0]],
            "escaped": int(escaped.sum())}


def scenario_arrays(bundle, config: dict[str, Any]) -> dict[str, np.ndarray]:
    """The bundle's simulated outcomes over every scenario id of robotarium.json: the rows of
    failures.parquet, then those of prior_sample.parquet (the order of scenario_labels)."""
    sets = [bundle.failures] + ([bundle.prior] if bundle.prior is not None else [])
    arrays = {k: np.concatenate([rows["arrays"][k] for rows in sets]) for k in bundle.failures["arrays"]}
    rows = len(arrays["repaired.cost"])
    if rows != config["scenarios"] or len(config.get("scenario_labels", [])) != rows:
        raise BundleError(f"{bundle.path / CONFIG_FILE}: {config['scenarios']} scenarios and "
                          f"{len(config.get('scenario_labels', []))} labels, but the bundle's "
                          f"Parquet files hold {rows} scenarios")
    return arrays


def analyze(bundle_path: str | Path, poses_path: str | Path, *, seekers: str | None = None,
            scenario: int | None = None) -> dict[str, Any]:
    """Measured vs predicted outcome of one Robotarium run of a search bundle."""
    bundle, config = _open(bundle_path)
    return _analyze_run(bundle, config, scenario_arrays(bundle, config), poses_path,
                        seekers=seekers, scenario=scenario)


def summarize(bundle_path: str | Path, poses_paths: list[str | Path], *,
              seekers: str | None = None, scenario: int | None = None) -> dict[str, Any]:
    """Every run analysed, and per scenario kind and seeker choice the failure rates of the
    complete runs: hardware (with a Clopper-Pearson interval) and predicted, same scenarios.
    seekers / scenario override the poses file's name and need a single poses file."""
    if (seekers is not None or scenario is not None) and len(poses_paths) != 1:
        raise BundleError(f"--seekers / --scenario name one run, but {len(poses_paths)} poses "
                          "files were given: give one, or name each file "
                          "poses_<seekers>_scenario<k>.npy")
    bundle, config = _open(bundle_path)
    arrays = scenario_arrays(bundle, config)
    runs = [_analyze_run(bundle, config, arrays, p, seekers=seekers, scenario=scenario)
            for p in poses_paths]
    level = float(bundle.manifest["failure_level"])
    counted = [r for r in runs if r["complete"]]
    rates = []
    for kind in SCENARIO_KINDS:
        for choice in SEEKERS_CHOICES:
            mine = [r for r in counted if r["kind"] == kind and r["seekers"] == choice]
            if not mine:
                continue
            rates.append({
                "kind": kind, "seekers": choice,
                "hardware": _rate(sum(r["measured_vs_measured_hiders"]["cost"] > level for r in mine),
                                  len(mine)),
                "hardware_planned_hiders": _rate(sum(r["measured"]["cost"] > level for r in mine),
                                                 len(mine)),
                "predicted": _rate(sum(r["predicted_bundle"]["cost"] > level for r in mine),
                                   len(mine))})
    left_out = [{"poses": r["poses"], "why": f"covers {r['game_seconds_covered']:.1f} of "
                 f"{r['game_seconds']:.1f} game seconds"} for r in runs if not r["complete"]]
    return {"bundle": str(bundle.path), "task": bundle.manifest["task"],
            "run_id": bundle.manifest["run_id"], "failure_level": level,
            "confidence": CONFIDENCE, "runs": runs, "rates": rates, "left_out": left_out}


def _rate(k: int, n: int) -> dict[str, Any]:
    from radium_core.evaluation import clopper_pearson

    low, high = clopper_pearson(int(k), n, CONFIDENCE)
    return {"failures": int(k), "runs": int(n), "rate": int(k) / n, "ci": [float(low), float(high)]}


def _open(bundle_path: str | Path):
    bundle = load_bundle(bundle_path)
    if CONFIG_FILE not in bundle.files:
        raise BundleError(f"{Path(bundle_path) / CONFIG_FILE}: missing; not a Robotarium bundle")
    return bundle, bundle.json(CONFIG_FILE)


def _analyze_run(bundle, config: dict[str, Any], arrays: dict[str, np.ndarray],
                 poses_path: str | Path, *, seekers: str | None = None,
                 scenario: int | None = None) -> dict[str, Any]:
    from envs.search.game import SearchGame
    from envs.search.task import ARENAS

    poses_path = Path(poses_path)
    match = _POSES_NAME.search(poses_path.name)
    if seekers is None or scenario is None:
        if match is None:
            raise BundleError(f"{poses_path}: name is not poses_<seekers>_scenario<k>.npy; "
                              "give the seekers and the scenario")
        seekers = seekers or match["seekers"]
        scenario = int(match["scenario"]) if scenario is None else scenario
    try:
        poses = np.load(poses_path, allow_pickle=False)
    except (OSError, ValueError) as err:
        raise BundleError(f"{poses_path}: not a plain .npy array ({err})") from None
    ns, nh = config["n_seekers"], config["n_hiders"]
    if poses.ndim != 3 or poses.shape[1:] != (3, ns + nh):
        raise BundleError(f"{poses_path}: shape {poses.shape}, expected (iterations, 3, {ns + nh})")
    if seekers not in config["seekers_choices"] or not 0 <= scenario < config["scenarios"]:
        raise BundleError(f"{poses_path}: seekers {seekers!r} / scenario {scenario} not in the bundle")
    label = config["scenario_labels"][scenario]

    scale, offset = config["frame"]["scale"], np.asarray(config["frame"]["offset_m"])
    time_scale = config["time"]["time_scale"]
    measured_t = np.arange(poses.shape[0]) * config["time"]["robotarium_time_step_s"] / time_scale
    xy = (poses[:, :2, :].transpose(0, 2, 1) - offset) / scale          # (K, robots, 2), task frame
    game_t = arrays[f"{seekers}.time"][scenario].astype(float)
    covered = game_t <= measured_t[-1] + 1e-9                            # the game times measured
    game_t = game_t[covered]
    flat = xy.reshape(len(measured_t), -1)
    resampled = np.stack([np.interp(game_t, measured_t, flat[:, j]) for j in range(flat.shape[1])],
                         axis=-1).reshape(len(game_t), ns + nh, 2)
    planned_seekers = arrays[f"{seekers}.seeker_positions"][scenario][covered]
    planned_hiders = arrays[f"{seekers}.hider_positions"][scenario][covered]

    name = bundle.manifest["task"]
    n_s, n_h, width, height = ARENAS[name]
    game = SearchGame(n_seekers=n_s, n_hiders=n_h, width=width, height=height)
    tracking = np.linalg.norm(resampled - np.concatenate([planned_seekers, planned_hiders], 1), axis=-1)
    return {
        "bundle": str(bundle.path), "poses": str(poses_path), "task": name,
        "run_id": bundle.manifest["run_id"], "seekers": seekers, "scenario": scenario,
        "kind": label["kind"], "index": label["index"],
        "complete": bool(covered.all()),
        "game_seconds_covered": float(game_t[-1]), "game_seconds": float(arrays[f"{seekers}.time"][scenario][-1]),
        "measured": _outcome(game, resampled[:, :ns], planned_hiders),
        "measured_vs_measured_hiders": _outcome(game, resampled[:, :ns], resampled[:, ns:]),
        "predicted": _outcome(game, planned_seekers, planned_hiders),
        "predicted_bundle": {"cost": float(arrays[f"{seekers}.cost"][scenario]),
                             "escaped": int(arrays[f"{seekers}.escaped"][scenario])},
        "tracking_error_m": {"mean": float(tracking.mean()), "max": float(tracking.max())},
        "sensing_radius_m": game.sensing_radius,
    }


def report(result: dict[str, Any]) -> str:
    m, mh, p = result["measured"], result["measured_vs_measured_hiders"], result["predicted"]
    window = ("the whole game" if result["complete"] else
              f"the first {result['game_seconds_covered']:.1f} of {result['game_seconds']:.1f} game seconds")
    lines = [f"{result['task']} run {result['run_id']}: {result['seekers']} seekers, scenario "
             f"{result['scenario']} ({result['kind']} {result['index']}), over {window}",
             f"{'':36s}{'cost J':>9s}  escaped hiders",
             f"{'predicted (simulation)':36s}{p['cost']:9.4f}  {p['escaped']} {p['escaped_hiders']}",
             f"{'measured seekers vs planned hiders':36s}{m['cost']:9.4f}  {m['escaped']} {m['escaped_hiders']}",
             f"{'measured seekers vs measured hiders':36s}{mh['cost']:9.4f}  {mh['escaped']} {mh['escaped_hiders']}",
             f"tracking error (task frame): mean {result['tracking_error_m']['mean']:.3f} m, "
             f"max {result['tracking_error_m']['max']:.3f} m; J > 0: some hider escaped "
             f"(sensing radius {result['sensing_radius_m']} m)"]
    return "\n".join(lines)


def summary_report(summary: dict[str, Any]) -> str:
    """Each run's report, then per scenario kind and seeker choice the failure rates."""
    pct = lambda r: f"{100 * r['rate']:5.1f}%"  # noqa: E731
    parts = [report(r) for r in summary["runs"]]
    lines = [f"{len(summary['runs'])} runs; failure: J > {summary['failure_level']:g} (an escape); "
             "hardware = measured seekers vs measured hiders",
             f"{'kind':17s} {'seekers':8s} {'runs':>4s}  hardware failure rate "
             f"[{100 * summary['confidence']:.0f}% Clopper-Pearson]   vs planned hiders   "
             "predicted (same scenarios)"]
    for r in summary["rates"]:
        hw, hp, pr = r["hardware"], r["hardware_planned_hiders"], r["predicted"]
        ci = f"[{100 * hw['ci'][0]:5.1f}%, {100 * hw['ci'][1]:5.1f}%]"
        lines.append(f"{r['kind']:17s} {r['seekers']:8s} {hw['runs']:4d}  "
                     f"{hw['failures']:3d}/{hw['runs']:<3d} {pct(hw)} {ci}      "
                     f"{hp['failures']:3d}/{hp['runs']:<3d} {pct(hp)}   "
                     f"{pr['failures']:3d}/{pr['runs']:<3d} {pct(pr)}")
    if not summary["rates"]:
        lines.append("(no complete run: no rates)")
    for item in summary["left_out"]:
        lines.append(f"left out of the rates (the run stopped early): {item['poses']}: {item['why']}")
    return "\n\n".join(parts + ["\n".join(lines)])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m hardware_export.robotarium_analyze",
                                     description=__doc__.splitlines()[0])
    parser.add_argument("bundle", help="bundles/search3v5/<run_id>")
    parser.add_argument("poses", nargs="+",
                        help="poses_<seekers>_scenario<k>.npy files from the Robotarium")
    parser.add_argument("--seekers", help="override the seekers named in the poses file name "
                        "(one poses file only)")
    parser.add_argument("--scenario", type=int, help="override the scenario id in the file name "
                        "(one poses file only)")
    parser.add_argument("--json", help="also write the runs and the rates as JSON here")
    args = parser.parse_args(argv)
    try:
        result = summarize(args.bundle, args.poses, seekers=args.seekers, scenario=args.scenario)
    except BundleError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(summary_report(result))
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
