"""A tiny task of your own: a point mass held at the origin by a PD controller (docs/own-task.md).

theta = the controller's gains (kp, kd); phi = the disturbance: the mass's start offset and a
constant push. J is the largest distance from the origin over a 3 s rollout (a smooth maximum,
so its gradient is informative everywhere); J > 1 m is a failure.

Run it (the module is found through $RADIUM_TASK_MODULES; its settings in my_task.yaml):

    export RADIUM_TASK_MODULES=$PWD/docs/examples/my_task.py
    python -m pipeline experiment point_mass --config docs/examples/my_task.yaml --executor local
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from envs import register_task
from envs.task import Task, blocks_from_sizes

NAME = "point_mass"
DT, STEPS = 0.1, 30          # 3 s at 10 Hz
MAX_FORCE = 2.0              # N; the controller's output saturates here (unit mass)
FAILURE_LEVEL = 1.0          # m: J above this is a failure
THETA0 = jnp.array([1.0, 0.5])           # nominal gains (kp 1/s^2, kd 1/s)
THETA_STD = 0.3                          # theta prior: Gaussian around THETA0
PHI_STD = jnp.array([0.5, 0.4])          # phi prior: start offset (m), push (N)


def rollout(theta, phi):
    """Positions (STEPS,) of the mass under gains theta = (kp, kd) and disturbance phi = (x0, w)."""
    kp, kd = theta[0], theta[1]
    x0, push = phi[0], phi[1]

    def step(state, _):
        x, v = state
        force = MAX_FORCE * jnp.tanh((-kp * x - kd * v) / MAX_FORCE) + push   # smooth saturation
        v = v + DT * force
        x = x + DT * v
        return (x, v), x

    _, xs = jax.lax.scan(step, (x0, jnp.zeros_like(x0)), None, length=STEPS)
    return xs


def cost(theta, phi):
    """J(theta, phi): a smooth maximum of |x_t| (log-sum-exp at sharpness 20, minus its offset)."""
    distance = jnp.sqrt(rollout(theta, phi) ** 2 + 1e-6)
    return jax.nn.logsumexp(20.0 * distance) / 20.0 - jnp.log(STEPS) / 20.0


def build() -> Task:
    """The Task: priors, the differentiable cost and a simulator for inspection and export."""
    return Task(
        name=NAME, theta_dim=2, phi_dim=2, failure_level=FAILURE_LEVEL,
        theta_blocks=blocks_from_sizes([("kp", 1, "1/s^2", "position gain"),
                                        ("kd", 1, "1/s", "velocity gain")]),
        phi_blocks=blocks_from_sizes([("x0", 1, "m", "start offset"),
                                      ("push", 1, "N", "constant push")]),
        init_theta=lambda key, n: THETA0 + THETA_STD * jax.random.normal(key, (n, 2)),
        sample_phi=lambda key, n: PHI_STD * jax.random.normal(key, (n, 2)),
        theta_logprior=lambda theta: -0.5 * jnp.sum(((theta - THETA0) / THETA_STD) ** 2),
        phi_logprior=lambda phi: -0.5 * jnp.sum((phi / PHI_STD) ** 2),
        cost=cost,
        simulate=lambda theta, phi: {"position": rollout(theta, phi), "cost": cost(theta, phi)},
        description="A point mass held at the origin by a saturating PD controller; "
                    "theta = (kp, kd), phi = (start offset, constant push); J = max |x| (m).",
        metadata={"dt_s": DT, "steps": STEPS, "max_force_n": MAX_FORCE, "units": "m, s, N"},
    )


register_task(NAME, build)
