"""Tasks for the fault tests, registered through $RADIUM_TASK_MODULES so Ray actors see them too.

power14_slow: power14 whose test-set evaluation (the driver's, once per round) also spins a
scalar loop for about a second (pure XLA, so its kernel goes into the persistent compilation cache;
host callbacks would not), so a run's rounds last long enough to kill something in the middle. It
adds 0 * (a finite number) to the cost, under stop_gradient: its numbers are power14's. Its chains'
kernels are power14's own: an in-process resume loads them from the cache that the undisturbed
power14 reference run filled (the actors, with their own XLA flags, compile theirs once).
power14_raising: power14 whose simulator raises when it runs inside a Ray actor (as it is traced
there), like simulator code that fails on the workers only (a missing dependency, a shape the
driver never tried). In the driver it is plain power14, so the driver's kernels come from the
compilation cache and the actors never compile anything: the error comes within seconds.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from envs.registry import make_task, register_task

BUSY_ITERATIONS = 48_000_000  # about 1 s on one core of the 2-core CI machine (test XLA flags)


def _raising():
    base = make_task("power14")

    def cost_batch(theta, phi):
        import ray

        if ray.is_initialized() and ray.get_runtime_context().get_actor_id() is not None:
            raise FloatingPointError("power flow diverged (test simulator failure)")
        return base.cost_batch(theta, phi)

    return dataclasses.replace(base, name="power14_raising", cost_batch=cost_batch)


def _slow():
    base = make_task("power14")

    def policy_batch(theta, phis):
        start = jax.lax.stop_gradient(jnp.sum(phis) * 0.0)
        spun = jax.lax.fori_loop(0, BUSY_ITERATIONS, lambda i, v: jnp.sin(v) * 0.999 + 1e-3, start)
        return base.policy_costs(theta, phis) + 0.0 * jax.lax.stop_gradient(spun)

    return dataclasses.replace(base, name="power14_slow", policy_batch=policy_batch)


register_task("power14_slow", _slow)
register_task("power14_raising", _raising)
