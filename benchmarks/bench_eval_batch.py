"""Seconds per rollout of a policy evaluation (the coordinator's test-set pass) against
`evaluation.batch_size`, per vision task.

Why: one vmap over 1000 rendered rollouts ran at about 1.2 s per highway rollout against 0.28 s
for one rollout alone; the evaluator's batches (a lax.map over vmapped chunks) pick the batch
size that keeps a rollout's working set small. Each task evaluates theta0 on the same
`--samples` prior draws for every batch size, in one process, side by side (all sizes compiled
first, then `--repeats` calls of each, interleaved; medians and ratios to the first size).
Run: nice .venv/bin/python benchmarks/bench_eval_batch.py [--tasks highway,...] [--samples 64]
[--batch-sizes 0,16,4,1] [--out F]  ->  benchmarks/results/eval_batch.json
(results: eval_batch_highway_run1.json has batch sizes 0 (= 64), 16, 4; eval_batch.json 4, 1, 2, 8;
eval_batch_shared_weights.json 4, 8, 16, 0 after the shared-weight batch, 2026-12-21)

`--measure workers`: the wall time of a whole PolicyEvaluator pass (failures + test set) with
`evaluation.workers` = 1 against 2 (`--workers`), per task with its own `evaluation.batch_size`
(or every one of `--batch-sizes`), alternating the layouts, medians
->  benchmarks/results/eval_workers.json (eval_workers_batch_4_vs_8.json: 2 workers, batch 4
against 8). One compiled evaluation call keeps about one core busy; `workers` shards the set
over threads.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
import time
from pathlib import Path

from host_info import host_cpu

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
    fns, first, costs = {}, {}, {}
    for b in batch_sizes:  # compile (and check) every size first, then time them interleaved
        fns[b] = policy_costs_fn(name, b)
        t0 = time.perf_counter()
        costs[b] = np.asarray(jax.block_until_ready(fns[b](theta, phis)))
        first[b] = time.perf_counter() - t0
    times = {b: [] for b in batch_sizes}
    for _ in range(repeats):  # alternate, so that drift of the shared host hits every size alike
        for b in batch_sizes:
            t0 = time.perf_counter()
            jax.block_until_ready(fns[b](theta, phis))
            times[b].append(time.perf_counter() - t0)
    rows, base = [], statistics.median(times[batch_sizes[0]])
    for b in batch_sizes:
        median = statistics.median(times[b])
        rows.append({"task": name, "batch_size": b, "samples": samples,
                     "s_per_rollout": median / samples, "all_s": times[b], "ratio_to_first": median / base,
                     "first_call_s": first[b],
                     "max_abs_diff_to_first": float(np.max(np.abs(costs[b] - costs[batch_sizes[0]])))})
        print(json.dumps(rows[-1]), flush=True)
    return rows


def time_workers(name: str, num_test: int, workers: list[int], repeats: int,
                 batch_sizes: list[int] | None = None) -> list[dict]:
    """Whole PolicyEvaluator passes for every (workers, batch size) layout, interleaved; batch
    sizes default to the task config's `evaluation.batch_size`."""
    import jax
    import numpy as np

    from envs import make_task
    from pipeline.config import load_config
    from pipeline.evaluator import PolicyEvaluator

    task = make_task(name)
    layouts = [(w, b) for w in workers for b in (batch_sizes or [load_config(name).evaluation.batch_size])]
    k_theta, k_phi = jax.random.split(jax.random.PRNGKey(0))
    theta = np.asarray(task.init_theta(k_theta, 1)[0])
    phis = np.asarray(task.sample_phi(k_phi, num_test + NUM_FAILURES))
    evaluators, first, costs = {}, {}, {}
    for w, b in layouts:
        evaluators[w, b] = PolicyEvaluator(task, NUM_FAILURES, num_test, b, False, w)
        t0 = time.perf_counter()
        costs[w, b] = np.concatenate(evaluators[w, b].costs(theta, phis[:NUM_FAILURES], phis[NUM_FAILURES:]))
        first[w, b] = time.perf_counter() - t0
    times = {layout: [] for layout in layouts}
    for _ in range(repeats):  # alternate, so that load on the machine hits every layout alike
        for layout in layouts:
            t0 = time.perf_counter()
            evaluators[layout].costs(theta, phis[:NUM_FAILURES], phis[NUM_FAILURES:])
            times[layout].append(time.perf_counter() - t0)
    base = statistics.median(times[layouts[0]])
    rows = []
    for w, b in layouts:
        median = statistics.median(times[w, b])
        rows.append({"task": name, "workers": w, "batch_size": b, "rollouts": num_test + NUM_FAILURES,
                     "median_s": median, "all_s": times[w, b], "ratio_to_first": median / base,
                     "first_call_s": first[w, b],
                     "max_abs_diff_to_first": float(np.max(np.abs(costs[w, b] - costs[layouts[0]])))})
        print(json.dumps(rows[-1]), flush=True)
    return rows


def save_rows(rows: list[dict], out: Path) -> None:
    """{when, machine, rows} into `out`, written to a temporary file and renamed."""
    from hardware_export.atomic import write_json

    out.parent.mkdir(parents=True, exist_ok=True)
    write_json(out, {"when": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
                     "machine": platform.processor() or platform.machine(), "cpu": host_cpu(),
                     "rows": rows})


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--measure", choices=("batch", "workers"), default="batch")
    parser.add_argument("--tasks", default=None, help="default: " + "; ".join(
        f"{tasks} ({measure})" for measure, (tasks, _) in DEFAULTS.items()))
    parser.add_argument("--samples", type=int, default=64)
    parser.add_argument("--batch-sizes", default=None,
                        help="default: 0,16,4,1 (batch); the task config's (workers)")
    parser.add_argument("--workers", default="1,2")
    parser.add_argument("--out", type=Path, default=None,
                        help=f"results file (default: {OUT.name}, or {OUT_WORKERS.name} for --measure workers)")
    parser.add_argument("--repeats", type=int, default=None, help="default: " + ", ".join(
        f"{repeats} ({measure})" for measure, (_, repeats) in DEFAULTS.items()))
    args = parser.parse_args()
    from pipeline.runtime import configure_jax

    configure_jax()
    default_tasks, default_repeats = DEFAULTS[args.measure]
    tasks, repeats = (args.tasks or default_tasks).split(","), args.repeats or default_repeats
    if args.measure == "workers":
        workers = [int(w) for w in args.workers.split(",")]
        sizes = [int(b) for b in args.batch_sizes.split(",")] if args.batch_sizes else None
        rows = [r for name in tasks
                for r in time_workers(name, args.samples - NUM_FAILURES, workers, repeats, sizes)]
        save_rows(rows, args.out or OUT_WORKERS)
        for r in rows:
            print(f"{r['task']:14s} workers {r['workers']} batch {r['batch_size']}: {r['median_s']:.3f} s "
                  f"({r['ratio_to_first']:.2f}x)")
        return
    sizes = [int(b) for b in (args.batch_sizes or "0,16,4,1").split(",")]
    rows = [r for name in tasks for r in time_batch_sizes(name, args.samples, sizes, repeats)]
    save_rows(rows, args.out or OUT)
    for r in rows:
        print(f"{r['task']:14s} batch {r['batch_size']:4d}: {r['s_per_rollout']:.4f} s per rollout")


if __name__ == "__main__":
    main()
