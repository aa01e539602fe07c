"""Seconds per rollout of a policy evaluation (the coordinator's test-set pass) against
`evaluation.batch_size`, per vision task.

Why: one vmap over 1000 rendered rollouts ran at about 1.2 s per highway rollout against 0.28 s
for one rollout alone; the evaluator's batches (a lax.map over vmapped chunks) pick the batch
size that keeps a rollout's working set small. Each task evaluates theta0 on the same
`--samples` prior draws for every batch size, in one process, side by side (medians of
`--repeats` after the compile). Run: nice .venv/bin/python benchmarks/bench_eval_batch.py
[--tasks highway,...] [--samples 64] [--batch-sizes 0,16,4,1]  ->  benchmarks/results/eval_batch.json
(results: eval_batch_highway_run1.json has batch sizes 0 (= 64), 16, 4; eval_batch.json 4, 1, 2, 8)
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
DEFAULT_TASKS = "highway,intersection,drone_static,grasp_box,highway_car"


def time_batch_sizes(name: str, samples: int, batch_sizes: list[int], repeats: int) -> list[dict]:
    import jax
    import numpy as np

    from envs import make_task
    from pipeline.coordinator import _policy_costs_fn

    task = make_task(name)
    k_theta, k_phi = jax.random.split(jax.random.PRNGKey(0))
    theta = np.asarray(task.init_theta(k_theta, 1)[0])
    phis = np.asarray(task.sample_phi(k_phi, samples))
    rows, reference = [], None
    for b in batch_sizes:
        fn = _policy_costs_fn(name, b)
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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", default=DEFAULT_TASKS)
    parser.add_argument("--samples", type=int, default=64)
    parser.add_argument("--batch-sizes", default="0,16,4,1")
    parser.add_argument("--repeats", type=int, default=2)
    args = parser.parse_args()
    from pipeline.runtime import configure_jax

    configure_jax()
    sizes = [int(b) for b in args.batch_sizes.split(",")]
    rows = [r for name in args.tasks.split(",") for r in time_batch_sizes(name, args.samples, sizes, args.repeats)]
    result = {"when": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "machine": platform.processor()
              or platform.machine(), "rows": rows}
    OUT.parent.mkdir(parents=True, exist_ok=True)
    tmp = OUT.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(result, indent=1))
    tmp.replace(OUT)
    for r in rows:
        print(f"{r['task']:14s} batch {r['batch_size']:4d}: {r['s_per_rollout']:.4f} s per rollout")


if __name__ == "__main__":
    main()
