"""Network policies' cost batches: pairs that each carry their weights against one shared policy.

Why: a vision task may set Task.cost_grid = envs.task.per_policy_cost_grid (the samplers' grid,
a lax.map over policies) and Task.policy_batch = shared_policy_batch (the test-set evaluation),
because vmap over pairs that each carry their own weights makes every convolution a per-example
one. This measures both against the flat batch, side by side in one process on one core (one
chain actor's share of this machine): value_and_grad of the repair grid w.r.t. the policies and
of the failure grid w.r.t. the environments (an actor's shapes for 5 chains on 2 cores: 3 x 5 and
5 x 3), and the evaluator's J of one policy on test samples. Not a task's setting: both variants
are built here. Run: .venv/bin/python benchmarks/bench_cost_grid.py [--tasks ...] -> results/cost_grid.json"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
OUT = ROOT / "benchmarks" / "results" / "cost_grid.json"
TASKS = "grasp_box,grasp_mug,highway,intersection,drone_static,drone_dynamic,highway_car"


def compare(name: str, thetas_n: int, phis_n: int, test_n: int, repeats: int) -> dict:
    import dataclasses

    import jax
    import jax.numpy as jnp

    from bench_grasp_floor import interleaved_medians
    from envs import make_task
    from envs.task import per_policy_cost_grid, shared_policy_batch
    from radium_core.logdensity import pairwise_costs

    task = make_task(name)
    variants = {"flat": dataclasses.replace(task, cost_grid=None, policy_batch=None),
                "per_policy": dataclasses.replace(task, cost_grid=per_policy_cost_grid(task.cost),
                                                  policy_batch=shared_policy_batch(task.cost))}
    k_theta, k_phi, k_test = jax.random.split(jax.random.PRNGKey(0), 3)
    theta0 = task.init_theta(k_theta, 1)[0]
    # distinct policies, as the repair chains are after their first step
    thetas = theta0 + 1e-3 * jax.random.normal(k_theta, (max(thetas_n, phis_n), task.theta_dim))
    phis = task.sample_phi(k_phi, max(thetas_n, phis_n))
    tests = task.sample_phi(k_test, test_n)
    cases = {  # label: (function of a task, arguments, rollouts per call)
        "repair_value_and_grad": (lambda t: jax.value_and_grad(lambda th: pairwise_costs(t, th, phis[:phis_n]).sum()),
                                  (thetas[:thetas_n],), thetas_n * phis_n),
        "failure_value_and_grad": (lambda t: jax.value_and_grad(lambda ph: pairwise_costs(t, thetas[:phis_n], ph).sum()),
                                   (phis[:thetas_n],), thetas_n * phis_n),
        "evaluation_forward": (lambda t: t.policy_costs, (theta0, tests), test_n),
    }
    out = {"grid": [thetas_n, phis_n], "test_samples": test_n}
    for label, (make_fn, args, rollouts) in cases.items():
        fns = {v: jax.jit(make_fn(t)) for v, t in variants.items()}
        values = {v: jax.block_until_ready(f(*args)) for v, f in fns.items()}
        ms = interleaved_medians({v: (lambda f=f: f(*args)) for v, f in fns.items()}, repeats)
        a, b = (jax.tree_util.tree_leaves(values[v]) for v in ("flat", "per_policy"))
        diff = max(float(jnp.max(jnp.abs(x - y)) / (jnp.max(jnp.abs(x)) + 1e-30)) for x, y in zip(a, b))
        out[label] = {"ms": ms, "ms_per_rollout": {v: m / rollouts for v, m in ms.items()},
                      "ratio_per_policy_to_flat": ms["per_policy"] / ms["flat"],
                      "max_relative_difference": diff}
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", default=TASKS)
    parser.add_argument("--thetas", type=int, default=3)
    parser.add_argument("--phis", type=int, default=5)
    parser.add_argument("--test-samples", type=int, default=20)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--pinned", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    from bench_vision import pinned_or_rerun, write_pinned_results

    if (status := pinned_or_rerun(__file__, args.pinned)) is not None:
        return status  # the pinned rerun's
    load = os.getloadavg()
    results = {}
    for name in args.tasks.split(","):
        r = results[name] = compare(name, args.thetas, args.phis, args.test_samples, args.repeats)
        print(f"{name}: per-policy / flat " + ", ".join(
            f"{k} {r[k]['ms']['flat']:.0f} -> {r[k]['ms']['per_policy']:.0f} ms "
            f"({r[k]['ratio_per_policy_to_flat']:.2f}x, max rel diff {r[k]['max_relative_difference']:.1e})"
            for k in ("repair_value_and_grad", "failure_value_and_grad", "evaluation_forward")), flush=True)
    path = OUT if args.tasks == TASKS else OUT.with_name(f"cost_grid_{args.tasks.replace(',', '_')}.json")
    write_pinned_results(path, "cost_grid_flat_vs_per_policy", args.repeats, load, results)
    return 0


if __name__ == "__main__":
    sys.exit(main())
