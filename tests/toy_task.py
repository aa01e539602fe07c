"""A toy task for tests of the pipeline's plumbing: J = |theta - phi|^2 on 3 + 3 dims.

Why: the pipeline's code paths (every method, the evaluator's batches) do not depend on the
simulator, and a power14 kernel takes 10-20 s of the suite to compile where this one takes a second.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from envs import register_task
from envs.task import Task, blocks_from_sizes

NAME = "toy_quadratic"


def small_gaussian_task(name: str, cost, failure_level: float) -> Task:
    """A 3 + 3-dimensional task with standard Gaussian priors (theta0 ~ N(0, 0.5^2)) and `cost`."""
    return Task(name=name, theta_dim=3, phi_dim=3, failure_level=failure_level,
                theta_blocks=blocks_from_sizes([("t", 3, "", "")]),
                phi_blocks=blocks_from_sizes([("p", 3, "", "")]),
                init_theta=lambda key, n: 0.5 * jax.random.normal(key, (n, 3)),
                sample_phi=lambda key, n: jax.random.normal(key, (n, 3)),
                theta_logprior=lambda t: -0.5 * jnp.sum(t ** 2),
                phi_logprior=lambda p: -0.5 * jnp.sum(p ** 2), cost=cost,
                simulate=lambda t, p: {"cost": cost(t, p)})


def _toy_task() -> Task:
    return small_gaussian_task(NAME, lambda theta, phi: jnp.sum((theta - phi) ** 2), 6.0)


def register_toy_task() -> str:
    """Register the toy task (in this process; idempotent) and return its name."""
    register_task(NAME, _toy_task)
    return NAME
