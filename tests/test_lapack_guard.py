"""A task whose cost calls LAPACK runs in-process without its evaluation next to the kernels.

jaxlib 0.10's LAPACK kernels (eigh, ...) wait inside XLA:CPU's intra-op pool; two at once in one
process can deadlock on 2 cores (seen with formation's former eigvalsh). The coordinator detects
LAPACK calls in the task's compiled cost and then evaluates between kernels instead."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from envs import make_task, register_task
from pipeline.config import load_config
from pipeline.coordinator import run_experiment
from toy_task import small_gaussian_task

SMALL = ["rounds=3", "steps_per_round=3", "quench_rounds=1", "chains=4",
         "evaluation.test_set_size=64", "tracking.enabled=false", "output.progress=false",
         "executor=local"]


def _eigh_task():
    """J = the largest eigenvalue of a 3x3 symmetric matrix built from theta and phi."""

    def cost(theta, phi):
        a = jnp.outer(theta, phi)
        return jnp.linalg.eigvalsh(a + a.T)[-1]

    return small_gaussian_task("toy_eigh", cost, 2.0)


def test_lapack_task_is_evaluated_between_kernels(isolated_project):
    register_task("toy_eigh", _eigh_task)
    assert make_task("toy_eigh").name == "toy_eigh"
    result = run_experiment(load_config("power14", SMALL + ["task=toy_eigh"]))
    assert result.summary["timing"]["evaluation_overlaps_kernels"] is False
    assert np.isfinite(result.summary["repaired"]["mean_cost"])


def test_tasks_without_lapack_keep_the_overlap(isolated_project):
    result = run_experiment(load_config("power14", SMALL))
    assert result.summary["timing"]["evaluation_overlaps_kernels"] is True
