"""Pairwise distances summed over a length-2 coordinate axis, two formulations side by side.

Why: XLA:CPU fuses `jnp.sum(diff * diff, -1)` over an (…, na, nb, 2) difference with its
consumer (formation's link sigmoid, search's soft-min) into unvectorised loops; summing the
coordinates one by one (`envs.smooth.pairwise_square_distance`) computes the same numbers. This
times both, forward and gradient, on the search12v20 (201 steps, 20 hiders x 12 seekers) and
formation10 (601 states, 10 x 10 drones) shapes, for 10 rollouts at once, medians of 7, in one
process on one core, single-threaded. Run: .venv/bin/python benchmarks/bench_short_axis.py
-> benchmarks/results/short_axis.json
"""

from __future__ import annotations

import os
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
OUT = ROOT / "benchmarks" / "results" / "short_axis.json"
ROLLOUTS, REPEATS = 10, 7


def cases():
    """label: (consumer of the squared distances (..., na, nb) -> (), shapes of a and b)."""
    import jax
    import jax.numpy as jnp

    from envs.smooth import softmin

    search = lambda d2: softmin(jnp.sqrt(d2 + 1e-4), 50.0)                      # noqa: E731
    formation = lambda d2: jnp.sum(jax.nn.sigmoid(20.0 * (0.25 - d2)))        # noqa: E731
    return {"search12v20 separations + soft-min": (search, (201, 20, 2), (201, 12, 2)),
            "formation10 link weights (sigmoid)": (formation, (601, 10, 2), (601, 10, 2))}


def reduced(a, b):
    import jax.numpy as jnp

    diff = a[..., :, None, :] - b[..., None, :, :]
    return jnp.sum(diff * diff, -1)


def measure() -> dict:
    import jax
    import numpy as np

    from envs.smooth import pairwise_square_distance

    rng = np.random.default_rng(0)
    forms = {"sum_over_axis": reduced, "by_coordinate": pairwise_square_distance}
    results = {}
    for label, (consumer, shape_a, shape_b) in cases().items():
        a = jax.numpy.asarray(rng.uniform(-1.5, 1.5, (ROLLOUTS,) + shape_a), "float32")
        b = jax.numpy.asarray(rng.uniform(-1.5, 1.5, (ROLLOUTS,) + shape_b), "float32")
        fns, values = {}, {}
        for form, dist in forms.items():
            one = lambda x, y, dist=dist: consumer(dist(x, y))                 # noqa: E731
            fns[(form, "forward")] = jax.jit(jax.vmap(one))
            fns[(form, "gradient")] = jax.jit(jax.vmap(jax.grad(one, argnums=(0, 1))))
        for key, fn in fns.items():
            values[key] = jax.block_until_ready(fn(a, b))
        times = {key: [] for key in fns}
        for _ in range(REPEATS):
            for key, fn in fns.items():
                t0 = time.perf_counter()
                jax.block_until_ready(fn(a, b))
                times[key].append(time.perf_counter() - t0)
        row = {}
        for kind in ("forward", "gradient"):
            ms = {form: 1e3 * statistics.median(times[(form, kind)]) / ROLLOUTS for form in forms}
            x, y = (jax.tree_util.tree_leaves(values[(form, kind)]) for form in forms)
            diff = max(float(np.max(np.abs(np.asarray(p) - np.asarray(q)))) for p, q in zip(x, y))
            row[kind] = {"ms_per_rollout": ms, "ratio": ms["by_coordinate"] / ms["sum_over_axis"],
                         "max_abs_difference": diff}
        results[label] = row
        print(f"{label}: " + ", ".join(
            f"{k} {row[k]['ms_per_rollout']['sum_over_axis']:.3f} -> "
            f"{row[k]['ms_per_rollout']['by_coordinate']:.3f} ms ({row[k]['ratio']:.2f}x, "
            f"max diff {row[k]['max_abs_difference']:.1e})" for k in ("forward", "gradient")),
            flush=True)
    return results


def main() -> int:
    from bench_vision import pinned_or_rerun, write_pinned_results

    if (status := pinned_or_rerun(__file__, "--pinned" in sys.argv)) is not None:
        return status  # the pinned rerun's
    load = os.getloadavg()
    results = measure()
    write_pinned_results(OUT, "short_axis_pairwise_distance", REPEATS, load, results,
                         rollouts_per_call=ROLLOUTS)
    return 0


if __name__ == "__main__":
    sys.exit(main())
