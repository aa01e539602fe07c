"""What a vision study costs on N nodes: measured per-rollout times times the conf's counts.

A chain step of either population evaluates J and its gradient against every chain of the other
population, and a round starts with one such evaluation at the chains' positions, so one
population's round costs (K + 1) x chains x chains rollouts with AD, and a cell
(one task, method and seed at its conf's budget) costs

    rounds x 2 x (K+1) x chains^2 x t_ad  the chains (t_ad: one rollout with AD, one XLA thread)
  + evaluations x test_set_size x t_fwd   the test-set evaluations (initial, every test_every, last)
  + compile                               once per node and task with a node-local JAX cache

with t_ad and t_fwd from benchmarks/results/vision.json (bench_vision.py, single-threaded, the
setting of a chain actor and of a sweep cell). A study runs its cells one core each (a sweep's
Ray tasks); the wall time on N nodes of C cores is the longest-first schedule of the cells on
N x C cores; the other column runs one cell per node at a time with its chains spread over the
node's cores (executor=ray). The per-round figure is also what executor=local (chains side by side on the
machine's cores) or ray auto (an actor per core) should take for one run: compare it with
bench_executors.py's measured round loop.

    .venv/bin/python benchmarks/cluster_cost_model.py [--cores-per-node 4] [--nodes 1,4,16]
        [--compile-seconds 120] [--seeds 2] [--out docs/results/cluster_cost_model.csv]
"""

from __future__ import annotations

import argparse
import csv
import heapq
import json
import math
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

VISION_STUDY_TASKS = ("highway", "intersection", "drone_static", "drone_dynamic", "grasp_box", "grasp_mug")
METHODS = ("r1", "r0", "gd_a", "gd_r", "l2c")


def cell_seconds(task: str, rollout: dict) -> dict[str, float]:
    """One cell's chain and evaluation seconds on one core, at the task's conf."""
    from pipeline.config import load_config

    config = load_config(task)
    t_ad, t_fwd = rollout["single_thread"]["with_ad_s"], rollout["single_thread"]["forward_s"]
    n, k = config.chains, config.steps_per_round
    evaluations = 1 + len({i for i in range(1, config.rounds + 1)
                           if i % config.evaluation.test_every == 0 or i == config.rounds})
    per_round = 2 * (k + 1) * n * n * t_ad
    return {"rounds": config.rounds, "steps_per_round": k, "chains": n, "t_ad": t_ad, "t_fwd": t_fwd,
            "round_one_core": per_round, "chains_seconds": config.rounds * per_round,
            "evaluation_seconds": evaluations * config.evaluation.test_set_size * t_fwd}


def schedule(durations: list[float], slots: int) -> float:
    """Wall time of running `durations` on `slots` cores, longest first, each on the first free core."""
    free = [0.0] * slots
    for d in sorted(durations, reverse=True):
        heapq.heappush(free, heapq.heappop(free) + d)
    return max(free)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--cores-per-node", type=int, default=4)
    parser.add_argument("--nodes", default="1,4,16")
    parser.add_argument("--seeds", type=int, default=2)
    parser.add_argument("--compile-seconds", type=float, default=120.0,
                        help="set-up of a task's first cell on a node (compiles); later cells load the cache")
    parser.add_argument("--vision-json", default=str(ROOT / "benchmarks/results/vision.json"))
    parser.add_argument("--out", default=str(ROOT / "docs/results/cluster_cost_model.csv"))
    args = parser.parse_args()
    rollouts = json.loads(Path(args.vision_json).read_text())["results"]
    cells = {task: cell_seconds(task, rollouts[task]) for task in VISION_STUDY_TASKS}
    repeats = len(METHODS) * args.seeds
    durations = [c["chains_seconds"] + c["evaluation_seconds"] for c in cells.values()
                 for _ in range(repeats)]
    # the other way to use a node: one cell at a time with its chains spread over the node's
    # cores (executor=ray, chains_per_actor=auto): ceil(chains / cores) waves of one-chain calls
    spread = [c["chains_seconds"] * math.ceil(c["chains"] / args.cores_per_node) / c["chains"]
              + c["evaluation_seconds"] for c in cells.values() for _ in range(repeats)]
    rows = []
    for nodes in (int(n) for n in args.nodes.split(",")):
        slots = nodes * args.cores_per_node
        # each node compiles each task once, on one of its cores, before its cells of that task
        compile_total = args.compile_seconds * len(VISION_STUDY_TASKS) * nodes
        wall = schedule(durations, slots) + args.compile_seconds
        rows.append({"nodes": nodes, "cores_per_node": args.cores_per_node, "cells": len(durations),
                     "core_hours": round((sum(durations) + compile_total) / 3600, 2),
                     "wall_hours": round(wall / 3600, 2),
                     "longest_cell_hours": round(max(durations) / 3600, 2),
                     "wall_hours_chains_spread": round((schedule(spread, nodes) + args.compile_seconds) / 3600, 2)})
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with open(out, "w", newline="") as f:
        writer = csv.DictWriter(f, list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    per_task = out.with_name(out.stem + "_cells.csv")
    with open(per_task, "w", newline="") as f:
        writer = csv.DictWriter(f, ["task", *next(iter(cells.values()))])
        writer.writeheader()
        writer.writerows({"task": t, **{k: (round(v, 4) if isinstance(v, float) else v)
                                        for k, v in c.items()}} for t, c in cells.items())
    for row in rows:
        print(row)
    for task, c in cells.items():
        print(f"{task}: one round {c['round_one_core']:.1f} s on one core, "
              f"{c['round_one_core'] * math.ceil(c['chains'] / 2) / c['chains']:.1f} s with its chains "
              f"on 2 cores, cell {(c['chains_seconds'] + c['evaluation_seconds']) / 60:.0f} min")


if __name__ == "__main__":
    main()
