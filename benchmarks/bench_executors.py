"""executor=local vs executor=ray (chains_per_actor=auto and 1), side by side, on one machine.

Each run is a fresh `python -m pipeline experiment TASK` process at the task's conf (plus the
overrides given) and MLflow tracking on (its own SQLite store), so Ray's start-up, compilation and logging are
all counted. Per run: wall time, setup and round-loop time, time until all actors are ready,
and the peak of the summed RSS of the whole process tree (driver, Ray's daemons, actors),
sampled every 0.2 s. "cold": an empty JAX compilation cache; "warm": the cache that layout's
cold run filled. Layouts alternate within each repeat, so slow phases of a noisy machine hit all alike;
ratios are of medians over the warm repeats (and of the cold runs). Round-loop times are also
given per round.
Usage: .venv/bin/python benchmarks/bench_executors.py [--quick] [--task power57] [--repeats 3]
       [--layouts local,ray_auto,ray_1] [--shared-cache] [key=value ...]
Results: bench-results/ (untracked), or benchmarks/results/ with RADIUM_BENCH_UPDATE=1 (results_dir.py).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from host_info import host_cpu
from results_dir import results_path

import psutil

ROOT = Path(__file__).resolve().parent.parent
LAYOUTS = {"local": ["executor=local"],
           "ray_auto": ["executor=ray", "ray.chains_per_actor=auto"],
           "ray_1": ["executor=ray", "ray.chains_per_actor=1"]}


def _tree_rss(root: psutil.Process) -> int:
    total = 0
    for proc in [root, *root.children(recursive=True)]:
        try:
            total += proc.memory_info().rss
        except psutil.Error:
            pass
    return total


def run_once(task: str, project: Path, cache: Path, overrides: list[str]) -> dict:
    env = {**os.environ, "RADIUM_PROJECT_DIR": str(project), "RADIUM_JAX_CACHE_DIR": str(cache)}
    env.pop("RAY_ADDRESS", None)
    with tempfile.TemporaryFile("w+") as log:
        start = time.perf_counter()
        proc = subprocess.Popen([sys.executable, "-m", "pipeline", "experiment", task,
                                 "--no-progress", *overrides], cwd=ROOT, env=env, stdout=log,
                                stderr=subprocess.STDOUT)
        peak, done = [0], threading.Event()

        def sample():
            root = psutil.Process(proc.pid)
            while not done.is_set():
                try:
                    peak[0] = max(peak[0], _tree_rss(root))
                except psutil.Error:
                    return
                done.wait(0.2)

        sampler = threading.Thread(target=sample, daemon=True)
        sampler.start()
        proc.wait()
        wall = time.perf_counter() - start
        done.set()
        sampler.join()
        if proc.returncode:
            log.seek(0)
            raise SystemExit(f"{overrides} failed:\n{log.read()[-3000:]}")
    summaries = sorted((project / "runs" / task).glob("*/summary.json"), key=os.path.getmtime)
    summary = json.loads(summaries[-1].read_text())
    timing = summary["timing"]
    return {"wall_s": wall, "setup_s": timing["setup_seconds"],
            "round_loop_s": timing["round_loop_seconds"],
            "actors_ready_s": timing["executor_startup"].get("ready_seconds"),
            "actors": timing["executor_startup"].get("actors"),
            "rounds": summary["config"]["rounds"],
            "peak_tree_rss_mb": peak[0] / 1024**2,
            "test_failure_rate": summary["repaired"]["failure_rate"],
            "test_mean_cost": summary["repaired"]["mean_cost"]}


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--task", default="power57")
    parser.add_argument("--repeats", type=int, default=3, help="warm runs per layout (0: the cold runs only)")
    parser.add_argument("--layouts", default=",".join(LAYOUTS))
    parser.add_argument("--quick", action="store_true",
                        help="make bench's check: power14, layouts local and ray_auto, 1 warm run each")
    parser.add_argument("--shared-cache", action="store_true",
                        help="one compilation cache for all layouts (the ray layouts then compile "
                             "their actors' kernels once: a heavy task's cold runs)")
    parser.add_argument("overrides", nargs="*", help="config overrides for every run")
    args = parser.parse_args()
    if args.quick:
        args.task, args.layouts, args.repeats = "power14", "local,ray_auto", 1
    layouts = args.layouts.split(",")
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        project = Path(tmp)
        for repeat in range(args.repeats + 1):
            for layout in layouts:
                kind = "cold" if repeat == 0 else "warm"
                # warm: the cache this layout's cold run filled
                cache = project / ("cache" if args.shared_cache else f"cache-{layout}")
                row = {"layout": layout, "cache": kind,
                       **run_once(args.task, project, cache, LAYOUTS[layout] + args.overrides)}
                rows.append(row)
                print(json.dumps(row), flush=True)

    rounds = rows[0]["rounds"]

    def median(layout, cache, key):
        values = [r[key] for r in rows if r["layout"] == layout and r["cache"] == cache
                  and r[key] is not None]
        return statistics.median(values) if values else None

    table = {}
    for layout in layouts:
        table[layout] = {f"{key}_{cache}": median(layout, cache, key)
                         for cache in ("cold", "warm")
                         for key in ("wall_s", "setup_s", "round_loop_s", "actors_ready_s",
                                     "peak_tree_rss_mb")}
    base = table[layouts[0]]
    for layout in layouts:
        for key in ("wall_s_warm", "round_loop_s_warm", "wall_s_cold", "round_loop_s_cold"):
            if table[layout][key] is not None and base[key]:  # --repeats 0: cold runs only
                table[layout][f"{key}_ratio_to_{layouts[0]}"] = table[layout][key] / base[key]
        for cache in ("cold", "warm"):
            loop = table[layout][f"round_loop_s_{cache}"]
            table[layout][f"round_loop_s_per_round_{cache}"] = None if loop is None else loop / rounds
    out = results_path(f"executors_{args.task}{'_quick' if args.quick else ''}.json")
    out.write_text(json.dumps({"task": args.task, "overrides": args.overrides,
                               "shared_cache": args.shared_cache, "cpu": host_cpu(),
                               "cpus": len(os.sched_getaffinity(0)), "medians": table,
                               "runs": rows}, indent=2))
    print(json.dumps(table, indent=2))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
