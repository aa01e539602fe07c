"""Policy evaluation for the coordinator: J of one policy on the failures and the test set.

Why apart from the round loop: the compiled cost kernels (batched, sharded over threads, compiled
in the background at start-up) and the statistics each round reports are one job of their own.
"""

from __future__ import annotations

import functools
from typing import Any

import numpy as np


class SimulationError(RuntimeError):
    """A task produced a non-finite value where the task contract promises a finite one."""


def metrics_dict(stats) -> dict[str, Any]:
    """The summary.json form of radium_core.evaluation.CostStatistics."""
    return {"failure_rate": float(stats.failure_rate),
            "failure_rate_ci": [float(stats.failure_rate_ci_low), float(stats.failure_rate_ci_high)],
            "failure_count": int(stats.failure_count),
            "mean_cost": float(stats.mean_cost), "p99_cost": float(stats.p99_cost),
            "max_cost": float(stats.max_cost), "min_cost": float(stats.min_cost),
            "std_cost": float(stats.std_cost)}


@functools.lru_cache(maxsize=16)
def policy_costs_fn(task_name: str, batch_size: int = 0):
    """jit((theta, phis: (m, dp)) -> J(theta, phis): (m,)), in batches of `batch_size` rollouts
    (a lax.map over them; the last is padded with copies of phis[0]), or one batch if 0."""
    import jax
    import jax.numpy as jnp

    from envs import make_task

    task = make_task(task_name)

    def batch_costs(theta, phis):
        return task.policy_costs(theta, phis)

    def costs(theta, phis):
        m = phis.shape[0]
        if batch_size == 0 or m <= batch_size:
            return batch_costs(theta, phis)
        num_batches = -(-m // batch_size)
        pad = jnp.broadcast_to(phis[:1], (num_batches * batch_size - m, phis.shape[1]))
        batches = jnp.concatenate([phis, pad]).reshape(num_batches, batch_size, phis.shape[1])
        return jax.lax.map(lambda b: batch_costs(theta, b), batches).reshape(-1)[:m]

    return jax.jit(costs)


@functools.lru_cache(maxsize=1)
def _jitted_cost_statistics():
    import jax

    from radium_core.evaluation import cost_statistics

    return jax.jit(cost_statistics, static_argnums=1)


class PolicyEvaluator:
    """J(theta, phi_j) of one policy against the failures + test set, or the failures alone (two
    fixed shapes), and the cost statistics of each part; compiled in the background at creation
    (the failures-only shape only if `failures_only_rounds`, else at its first use)."""

    def __init__(self, task, num_failures: int, num_test: int, batch_size: int = 0,
                 failures_only_rounds: bool = True, workers: int = 1):
        from pipeline.compile import compile_in_background

        self.failure_level = float(task.failure_level)
        self.num_failures = num_failures
        total = num_failures + num_test
        self.workers = max(1, min(workers, total))
        self.shard_size = -(-total // self.workers)  # the last shard is padded with phis[0]
        stats = _jitted_cost_statistics()
        costs_fn = policy_costs_fn(task.name, batch_size)
        theta = np.zeros(task.theta_dim, np.float32)
        jobs = {"costs": (costs_fn, (theta, np.zeros((self.shard_size, task.phi_dim), np.float32))),
                "failure_stats": (stats, (np.zeros(num_failures, np.float32), self.failure_level)),
                "test_stats": (stats, (np.zeros(num_test, np.float32), self.failure_level))}
        failure_job = {"failure_costs": (costs_fn, (theta, np.zeros((num_failures, task.phi_dim), np.float32)))}
        if failures_only_rounds:
            jobs.update(failure_job)
        self._compiled = compile_in_background(jobs)
        self._deferred = {} if failures_only_rounds else failure_job

    def _fn(self, name: str):
        if name in self._deferred:
            from pipeline.compile import compiled

            fn, args = self._deferred[name]
            return compiled(fn, *args)
        return self._compiled[name].result()

    @functools.cached_property
    def blocks_xla_pool(self) -> bool:
        """True if the task's compiled cost calls LAPACK (eigh, svd, ...). On jaxlib 0.10 such a
        custom call waits inside XLA:CPU's intra-op pool for its own sub-tasks, so two running
        at once in one process can take every pool thread and deadlock (2 cores: measured with
        a batched eigvalsh). Such tasks get no evaluation next to the in-process kernels."""
        return "lapack_" in self._fn("costs").as_text()

    def costs(self, theta: np.ndarray, phis: np.ndarray, test_phis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(costs of the failures (n,), costs of the test set (m,)) for policy `theta`: `workers`
        equal shards, side by side in threads (one after the other for a LAPACK task, see
        blocks_xla_pool)."""
        all_phis = np.concatenate([np.asarray(phis, np.float32), np.asarray(test_phis, np.float32)])
        total = all_phis.shape[0]
        padding = np.repeat(all_phis[:1], self.workers * self.shard_size - total, axis=0)
        shards = np.concatenate([all_phis, padding]).reshape(self.workers, self.shard_size, -1)
        theta = np.asarray(theta, np.float32)
        fn = self._fn("costs")

        def shard_costs(shard):
            return np.asarray(fn(theta, shard))

        if self.workers == 1 or self.blocks_xla_pool:
            parts = [shard_costs(shard) for shard in shards]
        else:
            from concurrent.futures import ThreadPoolExecutor

            with ThreadPoolExecutor(self.workers, thread_name_prefix="radium-eval") as pool:
                parts = list(pool.map(shard_costs, shards))
        costs = np.concatenate(parts)[:total]
        return costs[:self.num_failures], costs[self.num_failures:]

    def failure_costs(self, theta: np.ndarray, phis: np.ndarray) -> np.ndarray:
        """Costs of the failures (n,) alone: rounds that report no test figures, and the final
        failure set, skip the test set (for a vision task, minutes of rendering)."""
        return np.asarray(self._fn("failure_costs")(np.asarray(theta, np.float32),
                                                    np.asarray(phis, np.float32)))

    def statistics(self, costs: np.ndarray, part: str) -> dict:
        """metrics_dict of `costs` for part 'failure' or 'test' (host numbers)."""
        import jax

        stats = jax.device_get(self._fn(f"{part}_stats")(np.asarray(costs, np.float32)))
        return metrics_dict(stats)


def check_finite(task_name: str, what: str, values: np.ndarray, round_index: int) -> None:
    bad = ~np.isfinite(values)
    if bad.any():
        idx = np.flatnonzero(bad)[:5].tolist()
        raise SimulationError(f"task {task_name}: non-finite {what} at round {round_index} "
                              f"(entries {idx}); the task's cost and priors must stay finite")
