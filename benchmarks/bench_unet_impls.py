"""The grasp rollout with the U-Net decoders' implementations of before 2026-12-22 and of now.

Why: `envs.policies.nets.UNET_LAYER_IMPLS` picks, per decoder layer, XLA's transposed conv or one
matmul and a placement; this shows what that buys, side by side in one
process (same theta0 and phi, interleaved calls, medians), single-threaded on one core as a
throughput worker or chain actor: one rollout, and the samplers' and evaluator's batches; and
that J and its gradient agree to round-off.
Run: .venv/bin/python benchmarks/bench_unet_impls.py  ->  benchmarks/results/unet_impls.json
"""

from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
OUT = ROOT / "benchmarks" / "results" / "unet_impls.json"


BATCHED_CASES = ("repair_grid_value_and_grad", "failure_grid_value_and_grad", "evaluation_forward")


def batched_cases(task, theta0) -> dict:
    """The samplers' and the evaluator's batches through the task's own cost_grid / policy_batch:
    value_and_grad of a chain actor's repair grid (3 policies x 5 failures) w.r.t. the policies and
    of its failure grid (5 x 3) w.r.t. the environments, and J of theta0 on 20 test samples."""
    import jax

    from radium_core.logdensity import pairwise_costs

    k_theta, k_phi, k_test = jax.random.split(jax.random.PRNGKey(0), 3)
    thetas = theta0 + 1e-3 * jax.random.normal(k_theta, (5, task.theta_dim))
    phis, tests = task.sample_phi(k_phi, 5), task.sample_phi(k_test, 20)
    return {"repair_grid_value_and_grad": (
                jax.value_and_grad(lambda th: pairwise_costs(task, th, phis).sum()), (thetas[:3],)),
            "failure_grid_value_and_grad": (
                jax.value_and_grad(lambda ph: pairwise_costs(task, thetas, ph).sum()), (phis[:3],)),
            "evaluation_forward": (task.policy_costs, (theta0, tests))}


def measure(task_name: str, repeats: int) -> dict:
    from envs.policies.nets import UNET_LAYER_IMPLS, UNET_LAYER_IMPLS_BEFORE_2026_12_22

    variants = {"before": UNET_LAYER_IMPLS_BEFORE_2026_12_22, "now": UNET_LAYER_IMPLS}
    return dict(compare_before_and_now(task_name, repeats, {"unet_layer_impls": variants["before"]},
                                       {"unet_layer_impls": variants["now"]}), layer_impls=variants)


def compare_before_and_now(task_name: str, repeats: int, before: dict, now: dict,
                           now_first: bool = False) -> dict:
    """The grasp task built with make_grasp_task(task_name, **before) and (**now), compiled in that
    order (now_first: the other), timed side by side: one rollout forward and value_and_grad, and
    batched_cases; ratios now / before and the largest relative differences of J and gradients."""
    import jax
    import jax.numpy as jnp

    from bench_grasp_floor import interleaved_medians
    from envs.grasp.task import make_grasp_task

    k_theta, k_phi = jax.random.split(jax.random.PRNGKey(0))  # bench_vision's theta and phi
    fns, values = {}, {}
    order = [("now", now), ("before", before)] if now_first else [("before", before), ("now", now)]
    for label, kwargs in order:
        task = make_grasp_task(task_name, **kwargs)
        theta, phi = task.init_theta(k_theta, 1)[0], task.sample_phi(k_phi, 1)[0]
        forward = jax.jit(task.cost)
        with_ad = jax.jit(jax.value_and_grad(task.cost, argnums=(0, 1)))
        values[label] = with_ad(theta, phi)
        fns[f"{label}_forward"] = lambda f=forward, t=theta, p=phi: f(t, p)
        fns[f"{label}_value_and_grad"] = lambda g=with_ad, t=theta, p=phi: g(t, p)
        for case, (fn, args) in batched_cases(task, theta).items():
            fns[f"{label}_{case}"] = lambda f=jax.jit(fn), a=args: f(*a)
    ms = interleaved_medians(fns, repeats)
    (j0, (gt0, gp0)), (j1, (gt1, gp1)) = values["before"], values["now"]

    def rel(a, b):
        return float(jnp.max(jnp.abs(a - b)) / jnp.maximum(jnp.max(jnp.abs(a)), 1e-30))

    return {"ms": ms, "ratio_now_over_before": {
                case: ms[f"now_{case}"] / ms[f"before_{case}"]
                for case in ("forward", "value_and_grad", *BATCHED_CASES)},
            "J": {"before": float(j0), "now": float(j1)},
            "largest_relative_difference": {"J": rel(j0, j1), "dJ_dtheta": rel(gt0, gt1),
                                            "dJ_dphi": rel(gp0, gp1)}}


def describe(r: dict) -> str:
    ms, d, ratio = r["ms"], r["largest_relative_difference"], r["ratio_now_over_before"]
    return (f"forward {ms['before_forward']:.2f} -> {ms['now_forward']:.2f} ms ({ratio['forward']:.2f}x), "
            f"value_and_grad {ms['before_value_and_grad']:.2f} -> {ms['now_value_and_grad']:.2f} ms "
            f"({ratio['value_and_grad']:.2f}x); "
            + "".join(f"{c} {ms['before_' + c]:.1f} -> {ms['now_' + c]:.1f} ms ({ratio[c]:.2f}x); "
                      for c in BATCHED_CASES)
            + f"relative differences J {d['J']:.1e}, dJ/dtheta {d['dJ_dtheta']:.1e}, dJ/dphi {d['dJ_dphi']:.1e}")


def main() -> int:
    from bench_vision import run_pinned_task_benchmark

    return run_pinned_task_benchmark(__file__, __doc__, OUT, "unet_layer_impls_before_and_now", measure,
                                     describe, tasks="grasp_box,grasp_mug", repeats=40)


if __name__ == "__main__":
    sys.exit(main())
