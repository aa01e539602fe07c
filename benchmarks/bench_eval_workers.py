"""Wall time of a policy evaluation (failures + test set) with `evaluation.workers` = 1 against 2,
per task, side by side in one process.

Why: one compiled evaluation call keeps about one core busy, and for a vision task the
1000-sample test set is minutes of rendering; `workers` shards it over threads. Each task
evaluates theta0 on the same `--samples` prior draws with the task's own `evaluation.batch_size`,
alternating the layouts (`--repeats` timings each after the compile, medians). Run:
nice .venv/bin/python benchmarks/bench_eval_workers.py [--tasks highway,...] [--samples 64]
->  benchmarks/results/eval_workers.json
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
OUT = ROOT / "benchmarks" / "results" / "eval_workers.json"
DEFAULT_TASKS = "highway,drone_static,power57"
NUM_FAILURES = 4  # the run's failure population rides along in the same call


def time_workers(name: str, samples: int, workers: list[int], repeats: int) -> list[dict]:
    import jax
    import numpy as np

    from envs import make_task
    from pipeline.config import load_config
    from pipeline.coordinator import PolicyEvaluator

    task = make_task(name)
    batch_size = load_config(name).evaluation.batch_size
    k_theta, k_phi = jax.random.split(jax.random.PRNGKey(0))
    theta = np.asarray(task.init_theta(k_theta, 1)[0])
    phis = np.asarray(task.sample_phi(k_phi, samples + NUM_FAILURES))
    evaluators, first, costs = {}, {}, {}
    for w in workers:
        evaluators[w] = PolicyEvaluator(task, NUM_FAILURES, samples, batch_size, False, w)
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
        rows.append({"task": name, "workers": w, "batch_size": batch_size, "rollouts": samples + NUM_FAILURES,
                     "median_s": median, "all_s": times[w], "ratio_to_first": median / base,
                     "first_call_s": first[w],
                     "max_abs_diff_to_first": float(np.max(np.abs(costs[w] - costs[workers[0]])))})
        print(json.dumps(rows[-1]), flush=True)
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", default=DEFAULT_TASKS)
    parser.add_argument("--samples", type=int, default=60)
    parser.add_argument("--workers", default="1,2")
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    from pipeline.runtime import configure_jax

    configure_jax()
    workers = [int(w) for w in args.workers.split(",")]
    rows = [r for name in args.tasks.split(",") for r in time_workers(name, args.samples, workers, args.repeats)]
    result = {"when": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "machine": platform.processor()
              or platform.machine(), "rows": rows}
    OUT.parent.mkdir(parents=True, exist_ok=True)
    tmp = OUT.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(result, indent=1))
    tmp.replace(OUT)
    for r in rows:
        print(f"{r['task']:14s} workers {r['workers']}: {r['median_s']:.3f} s ({r['ratio_to_first']:.2f}x)")


if __name__ == "__main__":
    main()
