"""End-to-end benchmark: `python -m pipeline experiment power57` at the paper's hyperparameters.

Each run is a fresh process (compilation, MLflow logging and file writing included), timed
from outside, with its peak memory (max RSS). The first run starts with an empty JAX
compilation cache, the rest with a warm one. Goal: <= 60 s and <= 3 GB per run.
Usage: .venv/bin/python benchmarks/bench_experiment.py [--quick] [--task power57] [--methods r1,r0,gd_r]
Results: bench-results/ (untracked), or benchmarks/results/ with RADIUM_BENCH_UPDATE=1 (results_dir.py).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from host_info import host_cpu
from results_dir import results_path

ROOT = Path(__file__).resolve().parent.parent


def run_once(task: str, method: str, project: Path, extra: list[str]) -> dict:
    env = {**os.environ, "RADIUM_PROJECT_DIR": str(project)}
    with tempfile.TemporaryFile("w+") as log:
        start = time.perf_counter()
        proc = subprocess.Popen([sys.executable, "-m", "pipeline", "experiment", task,
                                 "--method", method, "--no-progress", *extra],
                                cwd=ROOT, env=env, stdout=log, stderr=subprocess.STDOUT)
        _, status, usage = os.wait4(proc.pid, 0)  # this child's own peak RSS (KiB on Linux)
        wall = time.perf_counter() - start
        proc.returncode = os.waitstatus_to_exitcode(status)
        if proc.returncode:
            log.seek(0)
            raise SystemExit(f"{method} failed:\n{log.read()[-3000:]}")
    peak_kib = usage.ru_maxrss
    summaries = sorted((project / "runs" / task).glob("*/summary.json"), key=os.path.getmtime)
    summary = json.loads(summaries[-1].read_text())
    return {"method": method, "wall_s": wall, "inner_wall_s": summary["wall_time_seconds"],
            "peak_rss_mb": peak_kib / 1024,
            "initial": summary["initial"], "repaired": summary["repaired"]}


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--task", default="power57")
    parser.add_argument("--methods", default="r1,r1,r0,gd_r",
                        help="first run is cold (empty compilation cache)")
    parser.add_argument("--quick", action="store_true",
                        help="make bench's check: --methods r1,r1 (one cold run, one warm)")
    parser.add_argument("extra", nargs="*", help="config overrides")
    args = parser.parse_args()
    if args.quick:
        args.methods = "r1,r1"
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        project = Path(tmp)
        for k, method in enumerate(args.methods.split(",")):
            row = run_once(args.task, method, project, args.extra)
            row["cache"] = "cold" if k == 0 else "warm"  # warm: cache shared with earlier runs (a new method still compiles its own kernels)
            rows.append(row)
            print(f"{method:5s} {row['cache']:4s} wall {row['wall_s']:6.1f} s (inside {row['inner_wall_s']:5.1f} s) "
                  f"peak {row['peak_rss_mb']:6.0f} MB | FR {row['initial']['failure_rate']:.3f} -> "
                  f"{row['repaired']['failure_rate']:.3f}, mean cost {row['initial']['mean_cost']:.3f} -> "
                  f"{row['repaired']['mean_cost']:.3f}", flush=True)
    out = results_path(f"experiment_{args.task}{'_quick' if args.quick else ''}.json")
    out.write_text(json.dumps({"task": args.task, "overrides": args.extra, "cpu": host_cpu(),
                               "runs": rows}, indent=2))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
