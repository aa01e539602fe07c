"""The convolutions' reverse passes with their patch matrices gathered at once, against k*k slices.

Why: `envs.policies.nets._patches` builds the (ho, wo, k*k*C) patch matrix of a conv's (and a
transposed conv's) weight gradient as one gather; before, it was k*k strided slices and their
concatenation (`_sliced_patches`, which the reverse passes use when it is put in `_patches`'
place here), which XLA:CPU runs as k*k separate copies. Side by side in one process (fresh
function objects per variant, interleaved calls, medians), single-threaded on one core as a chain
actor or throughput worker, in both compile orders, and the gradients bit for bit the same.
Run: .venv/bin/python benchmarks/bench_patches.py [--tasks a,b]  ->  benchmarks/results/patches.json
"""

from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
OUT = ROOT / "benchmarks" / "results" / "patches.json"
LABELS = ("slices", "gather")


def measure(task_name: str, repeats: int) -> dict:
    import jax
    import jax.numpy as jnp

    from bench_grasp_floor import interleaved_medians
    from bench_unet_impls import batched_cases
    from envs import make_task
    from envs.grasp.task import affordance_mse, policy_network
    from envs.policies import nets

    builders = {"slices": nets._sliced_patches, "gather": nets._patches}  # read while tracing
    task = make_task(task_name)
    k_theta, k_phi = jax.random.split(jax.random.PRNGKey(0))  # bench_vision's theta and phi
    theta, phi = task.init_theta(k_theta, 1)[0], task.sample_phi(k_phi, 1)[0]

    def cases() -> dict:  # new function objects each time: jit caches traces per function
        out = {"value_and_grad": (jax.value_and_grad(lambda t, p: task.cost(t, p), argnums=(0, 1)),
                                  (theta, phi))}
        if task_name.startswith("grasp_"):  # the U-Net alone, on a fixed image and target mask
            net = policy_network()
            image = jax.random.uniform(jax.random.PRNGKey(1), (64, 64, 1))
            truth = jax.random.uniform(jax.random.PRNGKey(2), (64, 64))
            out["unet_value_and_grad"] = (jax.value_and_grad(
                lambda t, x: affordance_mse(truth, net.apply(t, x)[0]), argnums=(0, 1)), (theta, image))
        if task.cost_grid is not None:
            out["repair_grid_value_and_grad"] = batched_cases(task, theta)["repair_grid_value_and_grad"]
        return out

    result = {"ms": {}, "ratio_gather_over_slices": {}, "bit_identical": {}}
    try:
        for order in (LABELS, LABELS[::-1]):
            fns, values = {}, {}
            for label in order:
                nets._patches = builders[label]
                for case, (fn, args) in cases().items():
                    compiled = jax.jit(fn).lower(*args).compile()
                    values[label, case] = compiled(*args)
                    fns[f"{label}_{case}"] = lambda f=compiled, a=args: f(*a)
            ms = interleaved_medians(fns, repeats)
            tag = "compiled_" + "_then_".join(order)
            result["ms"][tag] = ms
            result["ratio_gather_over_slices"][tag] = {
                case: ms[f"gather_{case}"] / ms[f"slices_{case}"] for case in cases()}
            for case in cases():
                same = all(bool(jnp.array_equal(a, b)) for a, b in zip(
                    *(jax.tree_util.tree_leaves(values[label, case]) for label in LABELS)))
                result["bit_identical"][case] = result["bit_identical"].get(case, True) and same
    finally:
        nets._patches = builders["gather"]
    return result


def describe(r: dict) -> str:
    parts = []
    for tag, ratios in r["ratio_gather_over_slices"].items():
        ms = r["ms"][tag]
        parts.append(f"{tag}: " + ", ".join(
            f"{case} {ms['slices_' + case]:.2f} -> {ms['gather_' + case]:.2f} ms ({ratio:.2f}x)"
            for case, ratio in ratios.items()))
    return "; ".join(parts) + f"; bit-identical {r['bit_identical']}"


def main() -> int:
    from bench_vision import run_pinned_task_benchmark

    return run_pinned_task_benchmark(__file__, __doc__, OUT, "conv_reverse_pass_patches", measure,
                                     describe, tasks="grasp_box,grasp_mug", repeats=40)


if __name__ == "__main__":
    sys.exit(main())
