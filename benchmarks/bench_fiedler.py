"""lambda_2 throughput: the plain-jnp `fiedler_value` (Householder tridiagonalisation + bisection)
against LAPACK's eigvalsh.

Why: eigvalsh lowers to the `lapack_ssyevd_ffi` custom call, which deadlocks two concurrent
batched eighs in one process and pays a call per matrix. This times both side by side in one
process (medians of 5): 15025 = 601 * 25 Laplacians at n = 5 and 10, forward and gradient, and
the formation5 / formation10 batch cost (100 pairs) with and without gradient, and writes
benchmarks/results/fiedler.json. (The Jacobi method used for n <= 6 until 2026-12-17 is in the
git history; its figures are in that commit's fiedler.json.)
Run: nice -n 10 .venv/bin/python benchmarks/bench_fiedler.py   (about 1-2 minutes on 2 cores)
"""

from __future__ import annotations

import json
import platform
import statistics
import sys
import time
from pathlib import Path

from host_info import host_cpu

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import envs.formation.swarm as swarm_module  # noqa: E402
from envs.formation.connectivity import fiedler_value, laplacian  # noqa: E402
from envs.registry import make_task  # noqa: E402

REPEATS = 5
MATRICES = 601 * 25
PAIRS = 100
OUT = ROOT / "benchmarks" / "results" / "fiedler.json"


def lapack_fiedler_value(weights):
    """LAPACK eigvalsh (a custom call)."""
    return jnp.linalg.eigvalsh(laplacian(weights))[..., 1]


IMPLEMENTATIONS = {"lapack_eigvalsh": lapack_fiedler_value, "tridiagonal": fiedler_value}


def median_ms(fn, *args) -> float:
    jax.block_until_ready(fn(*args))     # compile + warm
    times = []
    for _ in range(REPEATS):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(times)


def random_weights(n: int, count: int, seed: int = 0) -> jax.Array:
    rng = np.random.default_rng(seed)
    w = np.triu(rng.uniform(0.0, 1.0, (count, n, n)), 1)
    return jnp.asarray(w + np.swapaxes(w, -1, -2), jnp.float32)


def main() -> None:
    rows = []
    for n in (5, 10):
        w = random_weights(n, MATRICES)
        row = {"case": f"lambda2 n={n} x{MATRICES}"}
        for name, fn in IMPLEMENTATIONS.items():
            row[f"{name}_forward_ms"] = median_ms(jax.jit(fn), w)
            row[f"{name}_grad_ms"] = median_ms(jax.jit(jax.grad(lambda x, f=fn: f(x).sum())), w)
        rows.append(row)
    for task_name in ("formation5", "formation10"):
        task = make_task(task_name)
        key_t, key_p = jax.random.split(jax.random.key(0))
        theta, phi = task.init_theta(key_t, PAIRS), task.sample_phi(key_p, PAIRS)
        row = {"case": f"{task_name} cost x{PAIRS}"}
        for name, fn in IMPLEMENTATIONS.items():
            swarm_module.fiedler_value = fn      # cost_terms looks it up when traced
            batch = jax.vmap(task.cost)
            row[f"{name}_forward_ms"] = median_ms(jax.jit(batch), theta, phi)
            row[f"{name}_grad_ms"] = median_ms(jax.jit(jax.value_and_grad(
                lambda t, p, b=batch: b(t, p).sum(), argnums=(0, 1))), theta, phi)
        swarm_module.fiedler_value = fiedler_value
        rows.append(row)
    for row in rows:
        for kind in ("forward", "grad"):
            row[f"{kind}_speedup"] = row[f"lapack_eigvalsh_{kind}_ms"] / row[f"tridiagonal_{kind}_ms"]
    header = (f"{'case':28s} {'LAPACK fwd':>10s} {'tridiag fwd':>11s} {'x':>6s} "
              f"{'LAPACK grad':>11s} {'tridiag grad':>12s} {'x':>6s}   (ms, median of {REPEATS})")
    print(header)
    for r in rows:
        print(f"{r['case']:28s} {r['lapack_eigvalsh_forward_ms']:10.1f} {r['tridiagonal_forward_ms']:11.1f}"
              f" {r['forward_speedup']:6.2f} {r['lapack_eigvalsh_grad_ms']:11.1f}"
              f" {r['tridiagonal_grad_ms']:12.1f} {r['grad_speedup']:6.2f}")
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps({
        "measured_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "jax": jax.__version__, "machine": platform.machine(), "cpu": host_cpu(),
        "cpus": jax.local_device_count(),
        "repeats": REPEATS, "note": "grad: jax.grad of the sum (lambda2 rows); value_and_grad "
        "wrt (theta, phi) of the batch cost sum (formation rows)", "rows": rows}, indent=2) + "\n")
    print(f"wrote {OUT.relative_to(ROOT)}")


if __name__ == "__main__":
    main()
