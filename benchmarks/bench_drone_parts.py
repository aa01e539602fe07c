"""Where a drone rollout's forward time goes: the renders, their soft shadows, the CNN, the rest.

Why: drone_static's forward pass sat about 10 % over issue 5's goal (0.195 s, half the paper's
GPU 0.39 s) with 16 shadow steps, which led to the drones' 8. This splits one rollout
J(theta0, phi) into the 70 renders along its own trajectory (with and without the shadow march)
and the 70 CNN calls on its own images, in one process with bench_vision's threading,
interleaved medians; and the renders with other shadow-step budgets (which would change the
images, so theta0 too), with how far their RGB moves. Run:
.venv/bin/python benchmarks/bench_drone_parts.py [--tasks drone_static,drone_dynamic] [--repeats 9]
[--shadow-steps 16,4]  ->  benchmarks/results/drone_parts.json
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
OUT = ROOT / "benchmarks" / "results" / "drone_parts.json"


def measure(name: str, repeats: int, shadow_steps: list[int]) -> dict:
    import jax
    import jax.numpy as jnp

    from bench_grasp_floor import interleaved_medians
    from envs import make_task
    from envs.drone import task as drone

    task = make_task(name)
    n_trees, n_moving = drone.TASKS[name]
    cfg = drone.DroneConfig(name, n_trees, n_moving)
    k_theta, k_phi = jax.random.split(jax.random.PRNGKey(0))  # bench_vision's theta and phi
    theta, phi = task.init_theta(k_theta, 1)[0], task.sample_phi(k_phi, 1)[0]
    net = drone.drone_network()
    traj = jax.jit(task.simulate)(theta, phi)
    _, _, wind = drone.split_phi(cfg, phi)
    start = jnp.asarray(drone.START, phi.dtype)
    states = jnp.concatenate([start[None], traj["state"][:-1]])  # what each step rendered from
    trees = jnp.concatenate([drone.split_phi(cfg, phi)[0][None], traj["trees"][:-1]])

    def renders(c):
        """The rollout's renders, one per step, as one scan (the sum keeps them all live);
        -> (sum, (images, extras)), the CNN's inputs."""
        def step(acc, st):
            image, extra, _ = drone.observe(c, st[0], st[1], wind)
            return acc + image.sum() + extra.sum(), (image, extra)
        return jax.jit(lambda s, t: jax.lax.scan(step, 0.0, (s, t)))

    def with_shadow_steps(k):
        return dataclasses.replace(cfg, render=dataclasses.replace(cfg.render, shadow_steps=k))

    render_f, render_plain_f = renders(cfg), renders(with_shadow_steps(0))
    _, (images, extras) = render_f(states, trees)
    # other shadow budgets (each would change the images, hence theta0): their time and how far
    # their RGB moves from the task's own along this trajectory
    alternatives = {k: renders(with_shadow_steps(k)) for k in shadow_steps}
    rgb_change = {k: float(jnp.max(jnp.abs(f(states, trees)[1][0][..., 1:] - images[..., 1:])))
                  for k, f in alternatives.items()}

    def cnn_step(acc, x):
        return acc + drone.policy_action(net, theta, x[0], x[1]).sum(), None

    cnn_f = jax.jit(lambda ims, ex: jax.lax.scan(cnn_step, 0.0, (ims, ex))[0])
    cost_f = jax.jit(task.cost)
    # the whole rollout J with each other budget, same theta and phi: what the budget saves in J
    cost_alternatives = {k: jax.jit(drone.make_drone_task(name, render=with_shadow_steps(k).render).cost)
                         for k in shadow_steps}
    ms = interleaved_medians({
        "cost_forward": lambda: cost_f(theta, phi),
        "renders": lambda: render_f(states, trees),
        "renders_without_shadows": lambda: render_plain_f(states, trees),
        "cnn": lambda: cnn_f(images, extras),
        **{f"renders_with_{k}_shadow_steps": (lambda f=f: f(states, trees)) for k, f in alternatives.items()},
        **{f"cost_forward_with_{k}_shadow_steps": (lambda f=f: f(theta, phi))
           for k, f in cost_alternatives.items()},
    }, repeats)
    ms["rest"] = ms["cost_forward"] - ms["renders"] - ms["cnn"]
    return {"steps": cfg.horizon, "trees": n_trees, "shadow_steps": cfg.render.shadow_steps, "ms": ms,
            "max_rgb_change_with_shadow_steps": rgb_change,
            "shadow_share_of_cost": (ms["renders"] - ms["renders_without_shadows"]) / ms["cost_forward"]}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", default="drone_static,drone_dynamic")
    parser.add_argument("--repeats", type=int, default=9)
    parser.add_argument("--shadow-steps", default="16,4", help="other shadow-step budgets to time as well")
    args = parser.parse_args()
    from bench_vision import write_results
    from pipeline.runtime import configure_jax

    configure_jax()
    load = os.getloadavg()
    results = {}
    for name in args.tasks.split(","):
        steps = [int(k) for k in args.shadow_steps.split(",") if k]
        r = results[name] = measure(name, args.repeats, steps)
        print(f"{name}: " + ", ".join(f"{k} {v:.1f} ms" for k, v in r["ms"].items())
              + f"; shadows {100 * r['shadow_share_of_cost']:.0f} % of J; max RGB change "
              + str(r["max_rgb_change_with_shadow_steps"]), flush=True)
    write_results(OUT, {"benchmark": "drone_rollout_parts", "statistic": f"median of {args.repeats}, interleaved",
                        "measured_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                        "load_average_at_start": load, "results": results})
    return 0


if __name__ == "__main__":
    sys.exit(main())
