"""Power-flow throughput: JAX batched flows (with and without gradients) against pandapower runpp.

Why: the power tasks' speed decides how many RADIUM rounds fit in a run; this measures it side by
side on this machine (medians of several repeats) and writes powerflow.json.
Run: .venv/bin/python benchmarks/bench_powerflow.py [--quick]   (about 1-2 minutes on 2 cores)
Results: bench-results/ (untracked), or benchmarks/results/ with RADIUM_BENCH_UPDATE=1 (results_dir.py).
"""

from __future__ import annotations

import json
import logging
import os
import platform
import statistics
import sys
import time
import warnings
from pathlib import Path

from host_info import host_cpu
from results_dir import results_path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from envs.power.case_data import scaled_ppc  # noqa: E402
from envs.registry import make_task  # noqa: E402

REPEATS = 7


def median_time(fn, repeats: int = REPEATS) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def compiled(fn, *args):
    """(jitted fn, compile seconds): the first call, timed."""
    jitted = jax.jit(fn)
    t0 = time.perf_counter()
    jax.block_until_ready(jitted(*args))
    return jitted, time.perf_counter() - t0


def pandapower_seconds(case: str, repeats: int) -> float:
    warnings.filterwarnings("ignore")
    logging.getLogger("pandapower").setLevel(logging.ERROR)
    import pandapower as pp
    from pandapower.converter.pypower.from_ppc import from_ppc
    ppc = scaled_ppc(case)
    ppc["bus"][:, 9] = 138.0
    net = from_ppc(ppc, f_hz=60)
    run = lambda: pp.runpp(net, algorithm="nr", init="flat", calculate_voltage_angles=True,
                           numba=False)
    run()
    return median_time(run, repeats)


def pypower_seconds(case: str, repeats: int) -> float:
    from pypower.api import ppoption, runpf
    opt = ppoption(VERBOSE=0, OUT_ALL=0)
    return median_time(lambda: runpf(scaled_ppc(case), opt), repeats)


def bench_case(name: str, case: str, batches: tuple[int, ...], gradients: bool) -> dict:
    task = make_task(name)
    ref_pp = pandapower_seconds(case, 10)
    ref_pypower = pypower_seconds(case, 10)
    out = {"pandapower_runpp_s": ref_pp, "pypower_runpf_s": ref_pypower, "batches": {}}
    for batch in batches:
        theta = task.init_theta(jax.random.key(0), batch)
        phi = task.sample_phi(jax.random.key(1), batch)
        total = lambda th, ph: jnp.sum(task.cost_batch(th, ph))
        cost, c_cost = compiled(task.cost_batch, theta, phi)
        row = {"cost_s": median_time(lambda: cost(theta, phi)), "compile_cost_s": c_cost}
        row["flows_per_s"] = batch / row["cost_s"]
        row["us_per_flow"] = 1e6 * row["cost_s"] / batch
        row["speedup_vs_pandapower"] = ref_pp * row["flows_per_s"]
        J = np.asarray(cost(theta, phi))
        row["random_policy_failure_rate"] = float(np.mean(J > task.failure_level))
        row["nonconverged_rate"] = float(np.mean(J == np.float32(task.metadata["nonconverged_cost"])))
        if gradients:
            for arg, label in ((0, "theta"), (1, "phi")):
                vg, c_grad = compiled(jax.value_and_grad(total, argnums=arg), theta, phi)
                t = median_time(lambda: vg(theta, phi))
                row[f"cost_grad_{label}_s"] = t
                row[f"compile_grad_{label}_s"] = c_grad
                row[f"grad_{label}_over_cost"] = t / row["cost_s"]
                row[f"grad_{label}_flows_per_s"] = batch / t
                row[f"grad_{label}_speedup_vs_pandapower"] = ref_pp * batch / t
        out["batches"][str(batch)] = row
    return out


def main() -> None:
    import argparse

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true",
                        help="make bench's check: case57 at batch 100 only (and case14)")
    quick = parser.parse_args().quick
    t_start = time.perf_counter()
    results = {
        "machine": {"platform": platform.platform(), "python": platform.python_version(),
                    "cpus": os.cpu_count(), "cpu": host_cpu(), "jax": jax.__version__,
                    "device": str(jax.devices()[0]), "load_avg_1min": os.getloadavg()[0]},
        "repeats": REPEATS, "statistic": "median",
        "notes": "pandapower 3.5.6 without numba (not installed), net from_ppc of the PYPOWER "
                 "case, flat start; JAX float32, 7 Newton iterations, implicit gradients.",
        "case57": bench_case("power57", "case57", (100,) if quick else (100, 1000), gradients=True),
        "case14": bench_case("power14", "case14", (1000,), gradients=True),
    }
    results["total_seconds"] = time.perf_counter() - t_start
    out = results_path("powerflow_quick.json" if quick else "powerflow.json")
    out.write_text(json.dumps(results, indent=2))

    print(f"machine: {results['machine']['cpus']} CPUs, jax {jax.__version__}, "
          f"load {results['machine']['load_avg_1min']:.2f}; medians of {REPEATS}")
    for case in ("case57", "case14"):
        r = results[case]
        print(f"\n{case}: pandapower runpp {1e3 * r['pandapower_runpp_s']:.1f} ms/flow, "
              f"PYPOWER runpf {1e3 * r['pypower_runpf_s']:.1f} ms/flow")
        print(f"{'batch':>6} {'us/flow':>8} {'flows/s':>9} {'x pp':>6} {'grad th':>8} "
              f"{'x pp':>6} {'grad/cost':>9} {'grad phi':>8} {'grad/cost':>9} {'compile c/g':>12}")
        for batch, row in r["batches"].items():
            print(f"{batch:>6} {row['us_per_flow']:8.1f} {row['flows_per_s']:9.0f} "
                  f"{row['speedup_vs_pandapower']:6.0f} {1e3 * row['cost_grad_theta_s']:6.1f}ms "
                  f"{row['grad_theta_speedup_vs_pandapower']:6.0f} {row['grad_theta_over_cost']:9.2f} "
                  f"{1e3 * row['cost_grad_phi_s']:6.1f}ms {row['grad_phi_over_cost']:9.2f} "
                  f"{row['compile_cost_s']:5.1f}/{row['compile_grad_theta_s']:4.1f}s")
    print(f"\nwrote {out.relative_to(ROOT)} in {results['total_seconds']:.0f} s")


if __name__ == "__main__":
    main()
