"""Single- and double-integrator rollouts (explicit Euler under lax.scan), batched by broadcasting.

Why: the search agents are velocity-controlled points and the formation drones are point masses;
one home for the integrators keeps every task's time stepping identical and differentiable.
"""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp

from envs.smooth import safe_norm


def cap_speed(velocity, max_speed: float, eps: float = 1e-6):
    """velocity: (..., d) rescaled to norm <= max_speed (safe norm: finite gradient at 0)."""
    speed = safe_norm(velocity, eps)[..., None]
    return velocity * jnp.minimum(1.0, max_speed / speed)


def single_integrator(x0, velocity_fn: Callable, inputs, dt: float):
    """x_{k+1} = x_k + dt * velocity_fn(x_k, inputs[k]).

    x0: (..., d), inputs: (steps, ...) -> positions: (steps + 1, ..., d), x0 first."""
    def step(x, u):
        x_next = x + dt * velocity_fn(x, u)
        return x_next, x_next

    _, xs = jax.lax.scan(step, x0, inputs)
    return jnp.concatenate([x0[None], xs], axis=0)


def double_integrator(p0, v0, accel_fn: Callable, inputs, dt: float):
    """p_{k+1} = p_k + dt v_k, v_{k+1} = v_k + dt * accel_fn(p_k, v_k, inputs[k]) (explicit Euler).

    p0, v0: (..., d), inputs: (steps, ...) -> (positions, velocities), each (steps + 1, ..., d)."""
    def step(state, u):
        p, v = state
        nxt = (p + dt * v, v + dt * accel_fn(p, v, u))
        return nxt, nxt

    _, (ps, vs) = jax.lax.scan(step, (p0, v0), inputs)
    return (jnp.concatenate([p0[None], ps], axis=0), jnp.concatenate([v0[None], vs], axis=0))
