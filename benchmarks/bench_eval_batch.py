"""Seconds per rollout of a policy evaluation (the coordinator's test-set pass) against
`evaluation.batch_size`, per vision task.

Why: one vmap over 1000 rendered rollouts ran at about 1.2 s per highway rollout against 0.28 s
for one rollout alone; the evaluator's batches (a lax.map over vmapped chunks) pick the batch
size that keeps a rollout's working set small. Each task evaluates theta0 on the same
`--samples` prior draws for every batch size, in one process, side by side (medians of
`--repeats` after the compile). Run: nice .venv/bin/python benchmarks/bench_eval_batch.py
[--tasks highway,...] [--samples 64] [--batch-sizes 0,16,4,1]  ->  benchmarks/results/eval_batch.json
(results: eval_batch_highway_run1.json has batch sizes 0 (= 64), 16, 4; eval_batch.json 4, 1, 2, 8)

`--measure workers`: the wall time of a whole PolicyEvaluator pass (failures + test set) with
`evaluation.workers` = 1 against 2 (`--workers`), per task with its own `evaluation.batch_size`,
alternating the layouts, medians  ->  benchmarks/results/eval_workers.json. One compiled
evaluation call keeps about one core busy; `workers` shards the set over threads.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
OUT = ROOT / "benchmarks" / "results" / "eval_batch.json"
OUT_WORKERS = ROOT / "benchmarks" / "results" / "eval_workers.json"
DEFAULT_TASKS = "highway,intersection,drone_static,grasp_box,highway_car"
# per --measure: default tasks and repeats
DEFAULTS = {"batch": (DEFAULT_TASKS, 2), "workers": ("highway,drone_static,power57", 3)}
NUM_FAILURES = 4  # workers: the run's failure population rides along in the same call


def time_batch_sizes(name: str, samples: int, batch_sizes: list[int], repeats: int) -> list[dict]:
    import jax
    import numpy as np

    from envs import make_task
    from pipeline.evaluator import policy_costs_fn

    task = make_task(name)
    k_theta, k_phi = jax.random.split(jax.random.PRNGKey(0))
    theta = np.asarray(task.init_theta(k_theta, 1)[0])
    phis = np.asarray(task.sample_phi(k_phi, samples))
    rows, reference = [], None
    for b in batch_sizes:
        fn = policy_costs_fn(name, b)
        t0 = time.perf_counter()
        costs = np.asarray(jax.block_until_ready(fn(theta, phis)))
        first = time.perf_counter() - t0
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            jax.block_until_ready(fn(theta, phis))
            times.append(time.perf_counter() - t0)
        reference = costs if reference is None else reference
        rows.append({"task": name, "batch_size": b, "samples": samples,
                     "s_per_rollout": statistics.median(times) / samples, "all_s": times,
                     "first_call_s": first,
                     "max_abs_diff_to_first": float(np.max(np.abs(costs - reference)))})
        print(json.dumps(rows[-1]), flush=True)
    return rows


def time_workers(name: str, num_test: int, workers: list[int], repeats: int) -> list[dict]:
    import jax
    import numpy as np

    from envs import make_task
    from pipeline.config import load_config
    from pipeline.evaluator import PolicyEvaluator

    task = make_task(name)
    batch_size = load_config(name).evaluation.batch_size
    k_theta, k_phi = jax.random.split(jax.random.PRNGKey(0))
    theta = np.asarray(task.init_theta(k_theta, 1)[0])
    phis = np.asarray(task.sample_phi(k_phi, num_test + NUM_FAILURES))
    evaluators, first, costs = {}, {}, {}
    for w in workers:
        evaluators[w] = PolicyEvaluator(task, NUM_FAILURES, num_test, batch_size, False, w)
        t0 = time.perf_counter()
        costs[w] = np.concatenate(evaluators[w].costs(theta, phis[:NUM_FAILURES], phis[NUM_FAILURES:]))
        first[w] = time.perf_counter() - t0
    times = {w: [] for w in workers}
    for _ in range(repeats):  # alternate, so that load on the machine hits every layout alike
        for w in workers:
            t0 = time.perf_counter()
            evaluators[w].costs(theta, phis[:NUM_FAILURES], phis[NUM_FAILURES:])
            times[w].append(time.perf_counter() - t0)
    base = statistics.median(times[workers[0]])
    rows = []
    for w in workers:
        median = statistics.median(times[w])
        rows.append({"task": name, "workers": w, "batch_size": batch_size, "rollouts": num_test + NUM_FAILURES,
                     "median_s": median, "all_s": times[w], "ratio_to_first": median / base,
                     "first_call_s": first[w],
                     "max_abs_diff_to_first": float(np.max(np.abs(costs[w] - costs[workers[0]])))})
        print(json.dumps(rows[-1]), flush=True)
    return rows


def save_rows(rows: list[dict], out: Path) -> None:
    """{when, machine, rows} into `out`, written to a temporary file and renamed."""
    from hardware_export.atomic import write_json

    out.parent.mkdir(parents=True, exist_ok=True)
    write_json(out, {"when": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
                     "machine": platform.processor() or platform.machine(), "rows": rows})


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--measure", choices=("batch", "workers"), default="batch")
    parser.add_argument("--tasks", default=None, help="default: " + "; ".join(
        f"{tasks} ({measure})" for measure, (tasks, _) in DEFAULTS.items()))
    parser.add_argument("--samples", type=int, default=64)
    parser.add_argument("--batch-sizes", default="0,16,4,1")
    parser.add_argument("--workers", default="1,2")
    parser.add_argument("--repeats", type=int, default=None, help="default: " + ", ".join(
        f"{repeats} ({measure})" for measure, (_, repeats) in DEFAULTS.items()))
    args = parser.parse_args()
    from pipeline.runtime import configure_jax

    configure_jax()
    default_tasks, default_repeats = DEFAULTS[args.measure]
    tasks, repeats = (args.tasks or default_tasks).split(","), args.repeats or default_repeats
    if args.measure == "workers":
        workers = [int(w) for w in args.workers.split(",")]
        rows = [r for name in tasks for r in time_workers(name, args.samples - NUM_FAILURES, workers, repeats)]
        save_rows(rows, OUT_WORKERS)
        for r in rows:
            print(f"{r['task']:14s} workers {r['workers']}: {r['median_s']:.3f} s ({r['ratio_to_first']:.2f}x)")
        return
    sizes = [int(b) for b in args.batch_sizes.split(",")]
    rows = [r for name in tasks for r in time_batch_sizes(name, args.samples, sizes, repeats)]
    save_rows(rows, OUT)
    for r in rows:
        print(f"{r['task']:14s} batch {r['batch_size']:4d}: {r['s_per_rollout']:.4f} s per rollout")


if __name__ == "__main__":
    main()
