"""The grasp samplers' cost grids: each scene rendered once (the tasks' own grid) against a render per pair.

Why: envs.grasp.task's cost_grid renders the b scenes once and runs the U-Net per policy; the
generic envs.task.per_policy_cost_grid renders inside its loop over policies (a chain actor's
grids: 3 policies x 5 failures for the repair, 5 x 3 for the prediction). Side by side in one
process (fresh function objects per variant, interleaved calls, medians), single-threaded on one
core as a chain actor; `--reverse` compiles and calls the two in the opposite order.
Run: .venv/bin/python benchmarks/bench_grasp_grid.py [--tasks a,b] [--reverse]  ->  results/grasp_grid.json
"""

from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
OUT = ROOT / "benchmarks" / "results" / "grasp_grid.json"
REVERSE_ENV = "BENCH_GRASP_GRID_REVERSE"
CASES = ("repair_grid_value_and_grad", "failure_grid_value_and_grad", "forward_grid_5x5")


def measure(task_name: str, repeats: int, reverse: bool = False) -> dict:
    import dataclasses

    import jax
    import jax.numpy as jnp

    from bench_grasp_floor import interleaved_medians
    from bench_unet_impls import batched_cases
    from envs.grasp.task import make_grasp_task
    from envs.task import per_policy_cost_grid

    labels = ("render_per_pair", "render_once")
    order = labels[::-1] if reverse else labels
    fns, values = {}, {}
    for label in order:
        task = make_grasp_task(task_name)  # a new task: new function objects, compiled afresh
        if label == "render_per_pair":
            task = dataclasses.replace(task, cost_grid=per_policy_cost_grid(task.cost))
        k_theta, k_phi = jax.random.split(jax.random.PRNGKey(0))
        theta0 = task.init_theta(k_theta, 1)[0]
        cases = {c: v for c, v in batched_cases(task, theta0).items() if c in CASES}
        thetas = theta0 + 1e-3 * jax.random.normal(k_theta, (5, task.theta_dim))
        cases["forward_grid_5x5"] = (lambda th, ph, t=task: t.cost_grid(th, ph),
                                     (thetas, task.sample_phi(k_phi, 5)))
        for case, (fn, args) in cases.items():
            jitted = jax.jit(fn)
            values[label, case] = jitted(*args)
            fns[f"{label}_{case}"] = lambda f=jitted, a=args: f(*a)
    ms = interleaved_medians(fns, repeats)

    def rel(case: str) -> float:
        pairs = zip(*(jax.tree_util.tree_leaves(values[v, case]) for v in labels))
        return max(float(jnp.max(jnp.abs(a - b)) / (jnp.max(jnp.abs(a)) + 1e-30)) for a, b in pairs)

    return {"ms": ms, "compile_and_call_order": list(order),
            "ratio_once_over_per_pair": {c: ms[f"render_once_{c}"] / ms[f"render_per_pair_{c}"]
                                         for c in CASES},
            "largest_relative_difference": {c: rel(c) for c in CASES}}


def describe(r: dict) -> str:
    ms, ratio, d = r["ms"], r["ratio_once_over_per_pair"], r["largest_relative_difference"]
    return "; ".join(f"{c} {ms['render_per_pair_' + c]:.1f} -> {ms['render_once_' + c]:.1f} ms "
                     f"({ratio[c]:.2f}x, values and gradients within {d[c]:.0e})" for c in CASES)


def main() -> int:
    from bench_vision import run_pinned_task_benchmark

    import os

    if "--reverse" in sys.argv:  # not an option of the shared parser: the pinned rerun inherits it
        sys.argv.remove("--reverse")
        os.environ[REVERSE_ENV] = "1"
    reverse = os.environ.get(REVERSE_ENV) == "1"
    out = OUT.with_name("grasp_grid_reversed.json") if reverse else OUT
    return run_pinned_task_benchmark(__file__, __doc__, out, "grasp_grid_render_once_vs_per_pair",
                                     lambda name, repeats: measure(name, repeats, reverse), describe,
                                     tasks="grasp_box,grasp_mug", repeats=30)


if __name__ == "__main__":
    sys.exit(main())
