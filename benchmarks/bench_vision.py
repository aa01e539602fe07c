"""Rollout time of every vision task, forward and with reverse-mode AD, next to the paper's GPU.

Why: the vision tasks' speed goals on this CPU: forward <= half the paper's RTX A4000 figure, with exact
gradients <= the paper's figure in one process and <= half of it in throughput with one
single-threaded worker per core. A rollout = J(theta0, phi) for a prior sample (and its gradient
w.r.t. theta and phi). Also one process with XLA on one thread (a chain actor's setting). Run:
nice .venv/bin/python benchmarks/bench_vision.py [--quick] [--tasks a,b] [--repeats 5] [--no-throughput]
[--no-single-thread]  ->  vision.json (see below)
Results: bench-results/ (untracked), or benchmarks/results/ with RADIUM_BENCH_UPDATE=1 (results_dir.py).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
from results_dir import results_path  # noqa: E402

PAPER_GPU = {  # seconds per rollout on an RTX A4000 (paper, runtime table): forward, with AD
    "highway": (0.70, 1.72), "intersection": (2.22, 6.65), "drone_static": (0.39, 1.77),
    "drone_dynamic": (0.39, 1.77), "grasp_box": (0.0045, 0.0049), "grasp_mug": (0.0045, 0.0049),
}
SINGLE_THREAD = "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"


def _compile(fn, args) -> float:
    """Seconds of the first call (compile, or load from the persistent cache, plus one run)."""
    import jax

    t0 = time.perf_counter()
    jax.block_until_ready(fn(*args))
    return time.perf_counter() - t0


def _timed(fn, args, repeats: int) -> tuple[float, list[float]]:
    import jax

    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - t0)
    return statistics.median(times), times


def time_task(name: str, repeats: int, gradient_only: bool = False, barrier=None) -> dict:
    """Median wall seconds of one rollout (forward, with AD) of task `name` in this process;
    barrier: called after both compiles, before any timing (throughput workers start together)."""
    import jax

    from envs import make_task
    from pipeline.runtime import configure_jax

    configure_jax()
    task = make_task(name)
    k_theta, k_phi = jax.random.split(jax.random.PRNGKey(0))
    theta, phi = task.init_theta(k_theta, 1)[0], task.sample_phi(k_phi, 1)[0]
    forward = jax.jit(task.cost)
    grad = jax.jit(jax.value_and_grad(task.cost, argnums=(0, 1)))
    out = {}
    if not gradient_only:
        out["compile_forward_s"] = _compile(forward, (theta, phi))
    out["compile_with_ad_s"] = _compile(grad, (theta, phi))
    if barrier is not None:
        barrier()
    if not gradient_only:
        out["forward_s"], out["forward_all_s"] = _timed(forward, (theta, phi), repeats)
    out["with_ad_s"], out["with_ad_all_s"] = _timed(grad, (theta, phi), repeats)
    _, (g_theta, g_phi) = grad(theta, phi)
    out["gradient_finite"] = bool(jax.numpy.all(jax.numpy.isfinite(g_theta))
                                  and jax.numpy.all(jax.numpy.isfinite(g_phi)))
    return out


def _workers(name: str, repeats: int, cores: list[int], gradient_only: bool) -> list[dict]:
    """One single-threaded process pinned to each of `cores`; all compile, then all time at once."""
    env = dict(os.environ, XLA_FLAGS=SINGLE_THREAD)
    args = ["--repeats", str(repeats)] + (["--gradient-only"] if gradient_only else [])
    procs = [subprocess.Popen(["taskset", "-c", str(c), sys.executable, __file__, "--worker", name, *args],
                              env=env, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
             for c in cores]
    for p in procs:  # each says "ready" after its compiles
        line = p.stdout.readline().strip()
        if line != "ready":
            raise RuntimeError(f"throughput worker for {name} failed before timing (said {line!r})")
    for p in procs:
        p.stdin.write("go\n")
        p.stdin.flush()
    return [json.loads(p.communicate()[0].strip().splitlines()[-1]) for p in procs]


def single_thread(name: str, repeats: int) -> dict:
    """One single-threaded process alone on the last core: the one-process figures when XLA runs
    one thread (a chain actor's setting), next to the default two-thread process."""
    r = _workers(name, repeats, [sorted(os.sched_getaffinity(0))[-1]], gradient_only=False)[0]
    return {k: r[k] for k in ("forward_s", "forward_all_s", "with_ad_s", "with_ad_all_s")}


def throughput(name: str, repeats: int) -> dict:
    """One single-threaded worker per core, each timing `repeats` gradient rollouts after all have
    compiled; seconds per rollout = slowest worker's timed wall / (workers x repeats)."""
    cores = sorted(os.sched_getaffinity(0))
    results = _workers(name, repeats, cores, gradient_only=True)
    wall = max(sum(r["with_ad_all_s"]) for r in results)
    return {"workers": len(cores), "repeats_each": repeats,
            "with_ad_s_per_rollout": wall / (len(cores) * repeats),
            "worker_medians_s": [r["with_ad_s"] for r in results]}


def main() -> int:
    from envs.policies.conv_passes import conv_passes
    from envs.registry import VISION_TASKS

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", default=",".join(t for t in VISION_TASKS))
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--no-throughput", action="store_true")
    parser.add_argument("--no-single-thread", action="store_true",
                        help="skip the one-process figures with XLA on one thread")
    parser.add_argument("--quick", action="store_true",
                        help="make bench's check: highway only, 3 repeats, one process (two threads)")
    parser.add_argument("--worker", help=argparse.SUPPRESS)
    parser.add_argument("--gradient-only", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        def barrier():
            print("ready", flush=True)
            sys.stdin.readline()
        print(json.dumps(time_task(args.worker, args.repeats, args.gradient_only, barrier)))
        return 0
    if args.quick:
        args.tasks, args.repeats, args.no_throughput, args.no_single_thread = "highway", 3, True, True
    out = results_path("vision_quick.json" if args.quick else "vision.json")
    results = json.loads(out.read_text()).get("results", {}) if out.exists() else {}
    load = os.getloadavg()
    for name in args.tasks.split(","):
        # the shared host's speed drifts by up to 2x over hours: every row says when it ran
        r = {"measured_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
             "load_average_at_start": os.getloadavg(), "conv_passes": conv_passes(),
             **time_task(name, args.repeats)}
        if not args.no_single_thread:
            r["single_thread"] = single_thread(name, args.repeats)
        if not args.no_throughput:
            r["throughput"] = throughput(name, args.repeats)
        gpu = PAPER_GPU.get(name)
        if gpu:
            r["paper_gpu_s"] = {"forward": gpu[0], "with_ad": gpu[1]}
            r["goals_s"] = {"forward": gpu[0] / 2, "with_ad_one_process": gpu[1],
                            "with_ad_throughput": gpu[1] / 2}
            r["meets"] = {"forward": r["forward_s"] <= gpu[0] / 2,
                          "with_ad_one_process": r["with_ad_s"] <= gpu[1]}
            if "single_thread" in r:
                r["meets"]["forward_single_thread"] = r["single_thread"]["forward_s"] <= gpu[0] / 2
                r["meets"]["with_ad_one_process_single_thread"] = r["single_thread"]["with_ad_s"] <= gpu[1]
            if "throughput" in r:
                r["meets"]["with_ad_throughput"] = r["throughput"]["with_ad_s_per_rollout"] <= gpu[1] / 2
        results[name] = r
        tp = r.get("throughput", {}).get("with_ad_s_per_rollout")
        st = r.get("single_thread")
        print(f"{name:14s} forward {r['forward_s']:.4f} s  with AD {r['with_ad_s']:.4f} s"
              + (f"  one thread {st['forward_s']:.4f} / {st['with_ad_s']:.4f} s" if st else "")
              + (f"  throughput {tp:.4f} s/rollout" if tp else "")
              + (f"  (paper GPU {gpu[0]} / {gpu[1]} s)" if gpu else "")
              + f"  compile {r['compile_forward_s']:.0f} / {r['compile_with_ad_s']:.0f} s", flush=True)
        # after every task, so that a run stopped part-way keeps the rows it has measured
        write_results(out, {"benchmark": "vision_rollouts", "statistic": f"median of {args.repeats}",
                            "load_average_at_start": load, "results": results})
    return 0


def write_results(path: Path, out: dict) -> None:
    """Write `out` plus this machine's description as JSON to `path` (temporary file, rename)."""
    import jax

    from host_info import host_cpu

    out = {**out, "machine": {"platform": platform.platform(), "cpus": os.cpu_count(),
                              "cpu": host_cpu(), "jax": jax.__version__,
                              "device": str(jax.devices()[0])}}
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(out, indent=2))
    tmp.replace(path)


if __name__ == "__main__":
    sys.exit(main())
