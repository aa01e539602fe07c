"""The coordinator's per-round cost on Ray as a function of the number of chain actors.

For one population of n chains at one chain per actor (chains_per_actor=1), `advance` is timed
end to end next to the slowest actor's own compute; overhead = the rest (object-store put,
n actor calls, n results gathered and concatenated, scheduling). The in-process executor's
compute for the same n chains is measured alongside, which gives the cost model of
docs/cluster.md: a cluster with a CPU per chain does a round in about
t_chain(1) + overhead(n), one machine in about t_local(n) / (its useful cores).
Usage: .venv/bin/python benchmarks/bench_overhead.py [--quick] [--task power57] [--actors 1,2,4,8] [--calls 30]
Results: bench-results/ (untracked), or benchmarks/results/ with RADIUM_BENCH_UPDATE=1 (results_dir.py).
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

from host_info import host_cpu
from results_dir import results_path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--task", default="power57")
    parser.add_argument("--actors", default="1,2,4,8")
    parser.add_argument("--calls", type=int, default=30)
    parser.add_argument("--quick", action="store_true",
                        help="make bench's check: --actors 1,2 --calls 10")
    args = parser.parse_args()
    if args.quick:
        args.actors, args.calls = "1,2", 10

    from pipeline.ray_executor import ensure_ray

    ensure_ray()  # before JAX starts in this process
    from pipeline.runtime import configure_jax

    configure_jax(ROOT / ".jax_cache")
    import jax

    from envs import make_task
    from pipeline.config import load_config
    from pipeline.coordinator import round_settings
    from pipeline.executor import LocalExecutor
    from pipeline.ray_executor import RayExecutor
    from radium_core.methods import get_method

    task, method = make_task(args.task), get_method("r1")
    settings = round_settings(load_config(args.task))
    rows = []
    for n in [int(a) for a in args.actors.split(",")]:
        thetas = np.asarray(task.init_theta(jax.random.PRNGKey(0), n), np.float32)
        phis = np.asarray(task.sample_phi(jax.random.PRNGKey(1), n), np.float32)
        measured = {}
        for name, executor in (("local", LocalExecutor(task, method, settings, 0)),
                               ("ray", RayExecutor(task, method, settings, 0, chains_per_actor=1))):
            executor.set_populations(thetas, phis)
            executor.advance("predict", 1, 0.5, True, thetas)  # warm-up
            walls, computes, overheads = [], [], []
            for call in range(args.calls):
                start = time.perf_counter()
                res = executor.advance("predict", call + 2, 0.5, True, thetas)
                walls.append(time.perf_counter() - start)
                computes.append(res.compute_seconds)
                overheads.append(res.overhead_seconds)
            executor.close() if name == "local" else executor._kill_actors()
            measured[name] = {"wall_ms": 1e3 * statistics.median(walls),
                              "compute_ms": 1e3 * statistics.median(computes),
                              "overhead_ms": 1e3 * statistics.median(overheads)}
        row = {"chains": n, "ray_actors": n, **{f"{k}_{m}": v for k, d in measured.items()
                                                for m, v in d.items()}}
        rows.append(row)
        print(json.dumps(row), flush=True)
    n = np.array([r["chains"] for r in rows], float)
    over = np.array([r["ray_overhead_ms"] for r in rows])
    slope, intercept = np.polyfit(n, over, 1) if len(rows) > 1 else (0.0, float(over[0]))
    fit = {"overhead_ms_intercept": float(intercept), "overhead_ms_per_actor": float(slope)}
    print(json.dumps(fit))
    out = results_path(f"overhead_{args.task}{'_quick' if args.quick else ''}.json")
    out.write_text(json.dumps({"task": args.task, "cpu": host_cpu(), "population": "predict",
                               "calls": args.calls,
                               "rows": rows, "fit": fit}, indent=2))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
