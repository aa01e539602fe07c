"""pipeline.compile: kernels compiled side by side in threads must equal a plain jit."""

import time

import jax
import jax.numpy as jnp
import numpy as np

from pipeline.compile import compile_in_background


@jax.custom_jvp
def _slow_sin(x):
    return jnp.sin(x)


@_slow_sin.defjvp
def _slow_sin_jvp(primals, tangents):
    time.sleep(0.3)  # slow to trace: the other thread reaches JAX's memoised jvp thunk meanwhile
    (x,), (dx,) = primals, tangents
    return jnp.sin(x), jnp.cos(x) * dx


def test_two_gradients_of_one_shared_jit_with_a_custom_jvp_compile_side_by_side():
    """The executor's case: repair and predict updates differentiate one shared jitted cost (in
    different arguments) in two threads. Tracing both at once failed in JAX 0.10 with
    "StoreException: Store occupied" (formation5's lambda_2 is a custom_jvp); tracing is serialised."""
    shared = jax.jit(jax.vmap(lambda x, y: _slow_sin(x * y)))
    x = np.linspace(0.1, 1.0, 4, dtype=np.float32)
    y = np.float32(2.0) * x
    shared(x, y)  # its jaxpr, and the custom_jvp thunk inside it, are now cached and shared
    jobs = {name: (jax.jit(jax.value_and_grad(lambda a, b: jnp.sum(shared(a, b)), argnums=arg)), (x, y))
            for name, arg in (("theta", 0), ("phi", 1))}
    futures = compile_in_background(jobs)
    for name, arg in (("theta", 0), ("phi", 1)):
        value, grad = futures[name].result()(x, y)
        other = y if arg == 0 else x
        np.testing.assert_allclose(value, np.sum(np.sin(x * y)), rtol=1e-6)
        np.testing.assert_allclose(grad, np.cos(x * y) * other, rtol=1e-6)


def test_a_static_scalar_is_part_of_the_cached_kernel():
    """The evaluator's cost statistics take the failure level as a static argument, baked into
    the executable. The cache once keyed on shapes alone, so a second task in the same process
    (highway's J* 7.5, then highway_car's 2.2) was scored against the first task's level."""
    from pipeline.compile import compiled
    from radium_core.evaluation import cost_statistics

    stats = jax.jit(cost_statistics, static_argnums=1)
    costs = np.ones(8, np.float32)
    below = compiled(stats, np.zeros(8, np.float32), 0.5)(costs)
    above = compiled(stats, np.zeros(8, np.float32), 2.0)(costs)
    assert float(below.failure_rate) == 1.0 and float(above.failure_rate) == 0.0


def test_a_new_step_size_or_scale_reuses_the_compiled_population_update():
    """Tuning a run (repair.step_size, potential_scale, prior_weight) must not recompile its
    kernels: the sampler numbers are arguments, so the executor's jitted update and its compiled
    executable are the same for every value."""
    from pipeline.compile import compiled
    from pipeline.executor import jitted_population_update
    from radium_core import keys, methods
    from radium_core.rounds import RoundSettings
    from envs import make_task
    from toy_task import register_toy_task

    task = make_task(register_toy_task())
    method = methods.get_method("r1")
    first = jitted_population_update(task, method, RoundSettings(steps_per_round=2, step_size=0.1),
                                     keys.REPAIR)
    second = jitted_population_update(task, method, RoundSettings(
        steps_per_round=2, step_size=0.01, potential_scale=7.0, prior_weight=3.0), keys.REPAIR)
    assert first.jitted is second.jitted and first.numbers != second.numbers
    chain_keys = keys.chain_round_keys(0, keys.REPAIR, np.arange(3), 1)
    thetas, phis = np.zeros((3, 3), np.float32), np.ones((2, 3), np.float32)
    runs = [update.arguments(chain_keys, thetas, phis, np.float32(1.0), np.bool_(True))
            for update in (first, second)]
    assert compiled(first.jitted, *runs[0]) is compiled(second.jitted, *runs[1])
    moved = [np.asarray(update(*run[:5])[0]) for update, run in zip((first, second), runs)]
    assert not np.allclose(moved[0], moved[1])
