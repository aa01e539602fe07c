"""What happened on the 1/10-scale car: hardware failure rates from logged runs, next to the
simulation's prediction for the same scenarios.

Reads a highway_car bundle and one or more pose logs (CSV files, hardware_export.car_log, or
rosbag2 recordings, one run each, hardware_export.car_rosbag; formats in the bundle's README),
scores every run with the bundle's outcome_rule.json (the simulator's collision check and cost
J; J > J* is a failure) and prints, per scenario kind and policy, the hardware failure rate
with a 95% Clopper-Pearson interval and the predicted rate.

    python -m hardware_export.car_analyze BUNDLE LOG [LOG ...] [--topic NAME=TOPIC ...] [--json OUT]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any, Iterable

import numpy as np

from hardware_export.bundle import POLICIES, SCENARIO_KINDS, load_bundle
from hardware_export.car import OUTCOME_RULE
from hardware_export.car_log import LogError, read_car_log
from hardware_export.car_rosbag import TopicError, is_bag, read_car_bag, topic_map
from hardware_export.car_score import OutcomeScorer
from hardware_export.parquet import BundleError

CONFIDENCE = 0.95


def predictions(bundle) -> dict[str, dict[str, np.ndarray]]:
    """policy -> {'cost', 'collided', 'kind', 'index'} over all scenario ids of the bundle (the
    predicted failures, then the prior sample), from its Parquet files."""
    sets = [(SCENARIO_KINDS[0], bundle.failures)]
    if bundle.prior is not None:
        sets.append((SCENARIO_KINDS[1], bundle.prior))
    out = {}
    for policy in POLICIES:
        cols = {"cost": [], "collided": [], "kind": [], "index": []}
        for kind, rows in sets:
            n = rows["phi"].shape[0]
            cols["cost"].append(np.asarray(rows["arrays"][f"{policy}.cost"], np.float64))
            cols["collided"].append(np.asarray(rows["arrays"][f"{policy}.collided"], bool))
            cols["kind"].append(np.full(n, kind, object))
            cols["index"].append(np.arange(n))
        out[policy] = {k: np.concatenate(v) for k, v in cols.items()}
    return out


def _rate(k: int, n: int) -> dict[str, Any]:
    from radium_core.evaluation import clopper_pearson

    low, high = clopper_pearson(k, n, CONFIDENCE)
    return {"failures": int(k), "runs": int(n), "rate": k / n, "ci": [float(low), float(high)]}


def read_runs(bundle, rule, log_paths, scenarios: int, topics: dict[str, str]) -> list:
    """The runs of every log: a bag's one run (its topics mapped by `topics`), a CSV's runs."""
    start = bundle.json("policy.json")["start_state"]["ego_init"]
    n_cars = int(rule["other_cars"])
    return [run for path in log_paths
            for run in (read_car_bag(path, topics, scenarios, POLICIES, start) if is_bag(path)
                        else read_car_log(path, n_cars, scenarios, POLICIES))]


def analyze(bundle_path: str | Path, log_paths: list[str | Path],
            topics: Iterable[str] = ()) -> dict[str, Any]:
    """Every logged run scored, and the failure rates per scenario kind and policy (hardware
    with a Clopper-Pearson interval, predicted on the same scenarios); `topics`: "NAME=TOPIC"
    over car_rosbag's default mapping, for the bags among the logs."""
    bundle = load_bundle(bundle_path)
    if OUTCOME_RULE not in bundle.files:
        raise BundleError(f"{Path(bundle_path) / OUTCOME_RULE}: missing; not a car bundle "
                          f"(target {bundle.manifest.get('target')!r})")
    rule = bundle.json(OUTCOME_RULE)
    predicted = predictions(bundle)
    scenarios = len(predicted["repaired"]["cost"])
    mapping = topic_map(int(rule["other_cars"]), topics)
    runs = read_runs(bundle, rule, log_paths, scenarios, mapping)
    scorer = OutcomeScorer(rule)
    level = float(rule["failure_level"])
    scored = []
    for run in runs:
        outcome = scorer.score(run)
        p = predicted[run.policy]
        s = run.scenario
        outcome.update(kind=str(p["kind"][s]), index=int(p["index"][s]),
                       predicted_cost=float(p["cost"][s]),
                       predicted_failure=bool(p["cost"][s] > level),
                       predicted_collided=bool(p["collided"][s]))
        scored.append(outcome)
    rates = []
    for kind in SCENARIO_KINDS:
        for policy in POLICIES:
            mine = [o for o in scored if o["kind"] == kind and o["policy"] == policy]
            if not mine:
                continue
            hardware = _rate(sum(o["failure"] for o in mine), len(mine))
            rates.append({"kind": kind, "policy": policy, "hardware": hardware,
                          "predicted": _rate(sum(o["predicted_failure"] for o in mine), len(mine))})
    return {"bundle": str(bundle.path), "logs": [str(p) for p in log_paths],
            "task": bundle.manifest["task"], "run_id": bundle.manifest["run_id"],
            "topics": mapping if any(map(is_bag, log_paths)) else None,
            "failure_level": level, "confidence": CONFIDENCE, "runs": scored, "rates": rates}


def report(result: dict[str, Any]) -> str:
    pct = lambda r: f"{100 * r['rate']:5.1f}%"  # noqa: E731
    lines = [f"{result['task']} run {result['run_id']}: {len(result['runs'])} logged runs; "
             f"failure: J > {result['failure_level']}"]
    if result["topics"]:
        lines.append("bag topics: " + ", ".join(f"{k}={v}" for k, v in result["topics"].items()))
    lines.append(f"{'scenario':>8s}  {'kind':17s} {'index':>5s}  {'policy':8s} {'J hardware':>10s} "
                 f"{'J predicted':>11s}  failure hw/pred  collided hw/pred  min d (m)")
    for o in sorted(result["runs"], key=lambda o: (o["scenario"], o["policy"], o["log"])):
        lines.append(f"{o['scenario']:8d}  {o['kind']:17s} {o['index']:5d}  {o['policy']:8s} "
                     f"{o['cost']:10.3f} {o['predicted_cost']:11.3f}  "
                     f"{int(o['failure']):>7d}/{int(o['predicted_failure'])}       "
                     f"{int(o['collided']):>6d}/{int(o['predicted_collided'])}     "
                     f"{o['min_distance_m']:9.3f}")
    lines.append("")
    lines.append(f"{'kind':17s} {'policy':8s} {'runs':>4s}  hardware failure rate "
                 f"[{100 * result['confidence']:.0f}% Clopper-Pearson]   predicted (same scenarios)")
    for r in result["rates"]:
        hw, pr = r["hardware"], r["predicted"]
        ci = f"[{100 * hw['ci'][0]:5.1f}%, {100 * hw['ci'][1]:5.1f}%]"
        lines.append(f"{r['kind']:17s} {r['policy']:8s} {hw['runs']:4d}  "
                     f"{hw['failures']:3d}/{hw['runs']:<3d} {pct(hw)} {ci}      "
                     f"{pr['failures']:3d}/{pr['runs']:<3d} {pct(pr)}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m hardware_export.car_analyze",
                                     description=__doc__.splitlines()[0])
    parser.add_argument("bundle", help="bundles/highway_car/<run_id>")
    parser.add_argument("logs", nargs="+", help="pose logs: CSV files, or rosbag2 recordings "
                        "(a folder, .db3 or .mcap) named scenario<id>_<policy>[_...] (formats in "
                        "the bundle's README)")
    parser.add_argument("--topic", action="append", default=[], metavar="NAME=TOPIC",
                        help="a bag's topic of ego, car<i> or drive (repeat it; defaults: "
                             "ego=/odom, car<i>=/car<i>/pose, drive=/drive)")
    parser.add_argument("--json", help="also write the result as JSON here")
    args = parser.parse_args(argv)
    try:
        result = analyze(args.bundle, args.logs, args.topic)
    except (BundleError, LogError, TopicError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(report(result))
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
