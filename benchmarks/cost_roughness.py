"""How smooth is a task's cost in the policy weights at the scale of a repair step?

    python benchmarks/cost_roughness.py --tasks highway,grasp_box,power57 \
        --out benchmarks/results/cost_roughness.json

Moves θ0 by d·s·ξ (s: the repair preconditioner's per-block scale, ξ ~ N(0, I)) for shrinking
relative sizes d and records |J(θ0 + d·s·ξ, φ) - J(θ0, φ)| on prior scenarios. A smooth cost
shrinks in proportion to d; where it stops shrinking, the repair log-density L·J has a noise
floor of about L·|ΔJ| that no MALA step can get under, and step-size adaptation then drives the
step toward zero (docs/tuning.md).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

SIZES = (1e-2, 1e-3, 1e-4, 1e-5, 1e-6, 1e-7)


def roughness(task_name: str, scenarios: int, directions: int, seed: int) -> dict:
    import jax
    import jax.numpy as jnp
    import numpy as np

    from envs import make_task
    from pipeline.config import load_config
    from pipeline.tuning import population_scale
    from radium_core.keys import init_keys

    task, config = make_task(task_name), load_config(task_name, [])
    theta0 = jnp.asarray(task.init_theta(init_keys(seed).init_theta, 1)[0], jnp.float32)
    phis = jnp.asarray(task.sample_phi(jax.random.PRNGKey(seed + 1), scenarios), jnp.float32)
    scale = jnp.asarray(population_scale(task, "repair", "block"))
    costs = jax.jit(task.policy_costs)
    base = np.asarray(costs(theta0, phis))
    rows = []
    for d in SIZES:
        changes = np.abs(np.stack([
            np.asarray(costs(theta0 + d * scale * jax.random.normal(jax.random.PRNGKey(1000 + k),
                                                                    theta0.shape), phis)) - base
            for k in range(directions)]))
        rows.append({"relative_size": d, "median_abs_change": float(np.median(changes)),
                     "max_abs_change": float(changes.max())})
    largest = rows[0]["median_abs_change"]
    for row in rows:  # how far above a linear (smooth) shrink from the largest size each one is
        linear = largest * row["relative_size"] / SIZES[0]
        row["over_linear"] = row["median_abs_change"] / linear if linear > 0 else None
        row["logdensity_noise"] = config.repair.potential_scale * row["median_abs_change"]
        print(f"{task_name} d={row['relative_size']:g}: median |dJ| {row['median_abs_change']:.3g} "
              f"({row['over_linear']:.3g}x linear), L*|dJ| {row['logdensity_noise']:.3g}", flush=True)
    return {"task": task_name, "theta_dim": task.theta_dim, "failure_level": float(task.failure_level),
            "repair_potential_scale": config.repair.potential_scale, "scenarios": scenarios,
            "directions": directions, "mean_cost": float(base.mean()), "sizes": rows}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", required=True, help="comma-separated tasks")
    parser.add_argument("--scenarios", type=int, default=5, help="prior scenarios per size")
    parser.add_argument("--directions", type=int, default=3, help="random directions per size")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default=str(ROOT / "bench-results" / "cost_roughness.json"))
    args = parser.parse_args(argv)
    from pipeline.runtime import configure_jax

    configure_jax()
    results = [roughness(t, args.scenarios, args.directions, args.seed) for t in args.tasks.split(",")]
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"benchmark": "cost_roughness", "results": results}, indent=1) + "\n")
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
