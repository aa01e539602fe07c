"""A grasp render that marches the exact min union against one that marches the smooth union.

Why: RenderConfig.hard_min_march steps by min_i d_i (no exp per term) and refines the hit on the
smooth union; envs/grasp/scene.HARD_MIN_MARCH turns it on for the box only. This measures what it
buys in one process (same theta0 and phi, interleaved calls, medians), single-threaded on one core
as a throughput worker or chain actor: the render, J, value_and_grad w.r.t. (theta, phi), a chain
actor's repair grid and the evaluator's batch, and how far the two depth images are apart on 100
of the experiments' test samples (the mug shows why it keeps the smooth march).
Run: .venv/bin/python benchmarks/bench_march_union.py [--tasks a,b]  ->  benchmarks/results/march_union.json
"""

from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
OUT = ROOT / "benchmarks" / "results" / "march_union.json"


def compare_renders(task_name: str, configs: dict, repeats: int) -> dict:
    """Two grasp renders `configs` = {label_a: cfg, label_b: cfg}, side by side: ms of each case,
    the ratios b / a, and how far the two depth images are apart on 100 test samples."""
    import jax
    import numpy as np

    import envs.grasp.scene as gs
    from bench_grasp_floor import interleaved_medians
    from bench_unet_impls import batched_cases
    from envs.grasp.task import KINDS, make_grasp_task
    from radium_core.keys import init_keys

    kind = KINDS[task_name]
    k_theta, k_phi = jax.random.split(jax.random.PRNGKey(0))  # bench_vision's theta and phi
    fns, depths = {}, {}
    for label, cfg in configs.items():
        task = make_grasp_task(task_name, render=cfg)  # new functions: jit caches per function
        theta, phi = task.init_theta(k_theta, 1)[0], task.sample_phi(k_phi, 1)[0]
        cases = {"render": (lambda p, c=cfg: gs.observe(kind, p, c).depth, (phi,)),
                 "forward": (task.cost, (theta, phi)),
                 "value_and_grad": (jax.value_and_grad(task.cost, argnums=(0, 1)), (theta, phi))}
        batched = batched_cases(task, theta)
        cases.update({k: batched[k] for k in ("repair_grid_value_and_grad", "evaluation_forward")})
        for case, (fn, args) in cases.items():
            compiled = jax.jit(fn).lower(*args).compile()
            fns[f"{label}_{case}"] = lambda f=compiled, a=args: f(*a)
        test_phis = task.sample_phi(init_keys(0).test_set, 100)
        depths[label] = np.asarray(jax.jit(jax.vmap(lambda p, c=cfg: gs.observe(kind, p, c).depth))(test_phis))
    ms = interleaved_medians(fns, repeats)
    a, b = configs
    error = np.abs(depths[b] - depths[a])
    cases = [k[len(a) + 1:] for k in fns if k.startswith(a + "_")]
    return {"ms": ms, f"ratio_{b}_over_{a}": {c: ms[f"{b}_{c}"] / ms[f"{a}_{c}"] for c in cases},
            "depth_difference_100_test_samples": {
                "max_m": float(error.max()), "pixels_over_1mm": int((error > 1e-3).sum()),
                "pixels_over_1um": int((error > 1e-6).sum()), "pixels": int(error.size)}}


def measure(task_name: str, repeats: int) -> dict:
    import envs.grasp.scene as gs
    from envs.grasp.task import KINDS

    kind = KINDS[task_name]
    configs = {"smooth": gs.render_config(kind, hard_min_march=False),
               "exact_min": gs.render_config(kind, hard_min_march=True)}
    return {**compare_renders(task_name, configs, repeats),
            "shipped": "exact_min" if gs.HARD_MIN_MARCH[kind] else "smooth"}


def describe_renders(r: dict, a: str, b: str) -> str:
    """One line for compare_renders' result `r` of the renders labelled a and b."""
    d, ms = r["depth_difference_100_test_samples"], r["ms"]
    return ("; ".join(f"{c} {ms[f'{a}_{c}']:.2f} -> {ms[f'{b}_{c}']:.2f} ms ({x:.2f}x)"
                      for c, x in r[f"ratio_{b}_over_{a}"].items())
            + f"; depth apart by up to {d['max_m']:.1e} m, {d['pixels_over_1mm']} of {d['pixels']} "
              f"pixels over 1 mm, {d['pixels_over_1um']} over 1 um; shipped: {r['shipped']}")


def describe(r: dict) -> str:
    return describe_renders(r, "smooth", "exact_min")


def main() -> int:
    from bench_vision import run_pinned_task_benchmark

    return run_pinned_task_benchmark(__file__, __doc__, OUT, "march_exact_min_vs_smooth_union", measure,
                                     describe, tasks="grasp_box,grasp_mug", repeats=40)


if __name__ == "__main__":
    sys.exit(main())
