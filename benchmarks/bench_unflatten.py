"""Gradient rollouts with the networks' flat-parameter split transposed by JAX, and by split_flat.

Why: `envs.policies.layout.split_flat` gives unflattening a reverse pass of one concatenation;
JAX's own transpose of the slices pads each weight's cotangent to the full theta length and adds
them up. This shows what that costs, side by side in one process (same theta0 and phi,
interleaved calls, medians), single-threaded on one core as a throughput worker or chain actor,
and that J and its gradients are bit for bit the same.
Run: .venv/bin/python benchmarks/bench_unflatten.py [--tasks a,b]  ->  benchmarks/results/unflatten.json
"""

from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
OUT = ROOT / "benchmarks" / "results" / "unflatten.json"


def _by_slices(layout, flat) -> dict:
    """ParamLayout.unflatten before split_flat: plain slices (JAX transposes each into a pad)."""
    lead = flat.shape[:-1]
    return {name: flat[..., o:o + n].reshape(lead + shape)
            for (name, shape), o, n in zip(layout.entries, layout.offsets, layout.sizes)}


def measure(task_name: str, repeats: int) -> dict:
    import jax
    import jax.numpy as jnp

    from bench_grasp_floor import interleaved_medians
    from bench_unet_impls import batched_cases
    from envs import make_task
    from envs.policies.layout import ParamLayout

    split_unflatten = ParamLayout.unflatten
    task = make_task(task_name)
    k_theta, k_phi = jax.random.split(jax.random.PRNGKey(0))  # bench_vision's theta and phi
    theta, phi = task.init_theta(k_theta, 1)[0], task.sample_phi(k_phi, 1)[0]

    def cases() -> dict:  # new function objects each time: jit caches traces per function
        return {"value_and_grad": (jax.value_and_grad(task.cost, argnums=(0, 1)), (theta, phi)),
                "repair_grid_value_and_grad": batched_cases(task, theta)["repair_grid_value_and_grad"]}

    fns, values = {}, {}
    try:
        for label, unflatten in (("slices", _by_slices), ("split_flat", split_unflatten)):
            ParamLayout.unflatten = unflatten  # read while tracing: compile each variant now
            for case, (fn, args) in cases().items():
                compiled = jax.jit(fn).lower(*args).compile()
                values[(label, case)] = compiled(*args)
                fns[f"{label}_{case}"] = lambda f=compiled, a=args: f(*a)
    finally:
        ParamLayout.unflatten = split_unflatten
    ms = interleaved_medians(fns, repeats)
    identical = {case: all(bool(jnp.array_equal(a, b)) for a, b in zip(
                     jax.tree_util.tree_leaves(values[("slices", case)]),
                     jax.tree_util.tree_leaves(values[("split_flat", case)])))
                 for case in cases()}
    return {"ms": ms, "ratio_split_flat_over_slices": {
                case: ms[f"split_flat_{case}"] / ms[f"slices_{case}"] for case in cases()},
            "bit_identical": identical}


def describe(r: dict) -> str:
    return "; ".join(f"{case} {r['ms']['slices_' + case]:.2f} -> {r['ms']['split_flat_' + case]:.2f} ms "
                     f"({ratio:.2f}x, bit-identical {r['bit_identical'][case]})"
                     for case, ratio in r["ratio_split_flat_over_slices"].items())


def main() -> int:
    from bench_vision import run_pinned_task_benchmark

    return run_pinned_task_benchmark(__file__, __doc__, OUT, "unflatten_reverse_pass", measure, describe,
                                     tasks="grasp_box,grasp_mug,highway_car", repeats=40)


if __name__ == "__main__":
    sys.exit(main())
