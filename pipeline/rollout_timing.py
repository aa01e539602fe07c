"""Wall time of one rollout of a task, with and without reverse-mode AD (the paper's runtime table).

A rollout is J(theta, phi) for one prior sample; "with AD" is J and its gradient with respect to
both theta and phi. Compiled once, then timed over `trials` fresh prior samples on this machine.
"""

from __future__ import annotations

import time

import numpy as np


def time_rollouts(task, trials: int = 100, seed: int = 0) -> dict:
    """{'forward': (mean s, std s, median s), 'with_ad': (...), 'compile_seconds': ...}."""
    import jax

    key_theta, key_phi = jax.random.split(jax.random.PRNGKey(seed))
    thetas = np.asarray(task.init_theta(key_theta, trials))
    phis = np.asarray(task.sample_phi(key_phi, trials))
    forward = jax.jit(task.cost)
    with_ad = jax.jit(jax.value_and_grad(task.cost, argnums=(0, 1)))
    start = time.perf_counter()
    jax.block_until_ready(forward(thetas[0], phis[0]))
    jax.block_until_ready(with_ad(thetas[0], phis[0]))
    compile_seconds = time.perf_counter() - start
    out = {"compile_seconds": compile_seconds, "trials": trials}
    for name, fn in (("forward", forward), ("with_ad", with_ad)):
        times = []
        for i in range(trials):
            t0 = time.perf_counter()
            jax.block_until_ready(fn(thetas[i], phis[i]))
            times.append(time.perf_counter() - t0)
        t = np.array(times)
        out[name] = (float(t.mean()), float(t.std(ddof=1)), float(np.median(t)))
    return out
