"""How far can any policy near θ0 get? Fine-tunes θ0 with Adam on many prior scenarios and
reports the held-out test failure rate on the run's own test set, as a bound to compare a repair with.

    python benchmarks/repair_reach.py --tasks grasp_box,grasp_mug --seed 1 \
        --out benchmarks/results/repair_reach.json

Why: when repair ends `unclear`, this separates "the sampler did not find a better policy" from
"there is none this close to θ0". The objective is the repair potential's shape, the mean of
elu(J - J*) over `--train` scenarios drawn from the prior (a different key from the test set),
with no prior term, so it is an optimistic bound; the distance ||θ - θ0|| / ||θ0|| is recorded
beside each evaluation.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


def wilson(failures: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """The 95 % Wilson interval of a failure rate (the one the run summaries report)."""
    p = failures / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * ((p * (1 - p) / n + z * z / (4 * n * n)) ** 0.5) / (1 + z * z / n)
    return max(0.0, centre - half), min(1.0, centre + half)


def reach(task_name: str, seed: int, train: int, steps: int, batch: int, learning_rate: float,
          eval_every: int, chunk: int) -> dict:
    import jax
    import jax.numpy as jnp
    import numpy as np
    import optax

    from envs import make_task
    from pipeline.config import load_config
    from radium_core.keys import init_keys

    task, config = make_task(task_name), load_config(task_name, [f"seed={seed}"])
    keys = init_keys(seed)
    theta0 = jnp.asarray(task.init_theta(keys.init_theta, 1)[0], jnp.float32)
    test_phis = jnp.asarray(task.sample_phi(keys.test_set, config.evaluation.test_set_size), jnp.float32)
    train_key, batch_key = jax.random.split(jax.random.fold_in(jax.random.PRNGKey(seed), 7919))
    train_phis = jnp.asarray(task.sample_phi(train_key, train), jnp.float32)
    level = float(task.failure_level)

    def loss(theta, phis):  # the repair potential's shape: a linear penalty beyond J*
        return jax.nn.elu(task.policy_costs(theta, phis) - level).mean()

    optimizer = optax.adam(learning_rate)

    @jax.jit
    def step(theta, opt_state, key):
        phis = train_phis[jax.random.choice(key, train, (batch,), replace=False)]
        value, grad = jax.value_and_grad(loss)(theta, phis)
        updates, opt_state = optimizer.update(grad, opt_state)
        return optax.apply_updates(theta, updates), opt_state, value

    costs_chunk = jax.jit(task.policy_costs)

    def failure_rate(theta, phis) -> tuple[int, float]:
        costs = np.concatenate([np.asarray(costs_chunk(theta, phis[i:i + chunk]))
                                for i in range(0, phis.shape[0], chunk)])
        return int((costs > level).sum()), float(costs.mean())

    def record(i, theta, seconds):
        failures, mean_cost = failure_rate(theta, test_phis)
        train_failures, _ = failure_rate(theta, train_phis)
        n = int(test_phis.shape[0])
        low, high = wilson(failures, n)
        row = {"step": i, "test_failure_rate": failures / n, "test_ci": [low, high],
               "test_mean_cost": mean_cost, "train_failure_rate": train_failures / train,
               "relative_distance": float(jnp.linalg.norm(theta - theta0) / jnp.linalg.norm(theta0)),
               "seconds": round(seconds, 1)}
        print(f"{task_name} step {i}: test {100 * row['test_failure_rate']:.1f}% "
              f"[{100 * low:.1f}, {100 * high:.1f}], train {100 * row['train_failure_rate']:.1f}%, "
              f"distance {row['relative_distance']:.3g}", flush=True)
        return row

    start = time.perf_counter()
    theta, opt_state = theta0, optimizer.init(theta0)
    history = [record(0, theta, 0.0)]
    for i in range(1, steps + 1):
        theta, opt_state, _ = step(theta, opt_state, jax.random.fold_in(batch_key, i))
        if i % eval_every == 0 or i == steps:
            history.append(record(i, theta, time.perf_counter() - start))
    best = min(history, key=lambda r: r["test_failure_rate"])
    return {"task": task_name, "seed": seed, "failure_level": level, "theta_dim": task.theta_dim,
            "train_scenarios": train, "batch": batch, "steps": steps, "learning_rate": learning_rate,
            "test_set_size": int(test_phis.shape[0]), "initial": history[0], "best": best,
            "history": history}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", required=True, help="comma-separated tasks")
    parser.add_argument("--seed", type=int, default=1, help="the run seed whose test set is used")
    parser.add_argument("--train", type=int, default=512, help="prior scenarios to fine-tune on")
    parser.add_argument("--steps", type=int, default=400)
    parser.add_argument("--batch", type=int, default=64)
    parser.add_argument("--learning-rate", type=float, default=1e-4)
    parser.add_argument("--eval-every", type=int, default=50)
    parser.add_argument("--chunk", type=int, default=100, help="test scenarios per evaluation call")
    parser.add_argument("--out", default=str(ROOT / "bench-results" / "repair_reach.json"))
    args = parser.parse_args(argv)
    from pipeline.runtime import configure_jax

    configure_jax()
    results = [reach(t, args.seed, args.train, args.steps, args.batch, args.learning_rate,
                     args.eval_every, args.chunk) for t in args.tasks.split(",")]
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"benchmark": "repair_reach", "command": " ".join(sys.argv),
                               "results": results}, indent=1) + "\n")
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
