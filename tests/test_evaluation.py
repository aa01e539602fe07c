"""Test-set statistics: the exact Clopper-Pearson interval against scipy, cost summaries on known arrays.

Each function is compiled once (module-level jit, one input shape, XLA's lowest backend optimisation
level) to keep the suite fast.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.stats

from radium_core.evaluation import clopper_pearson, cost_statistics, repair_verdict

FAST_COMPILE = {"xla_backend_optimization_level": 0}
CLOPPER_PEARSON = jax.jit(clopper_pearson, compiler_options=FAST_COMPILE)
COST_STATISTICS = jax.jit(cost_statistics, compiler_options=FAST_COMPILE)


def scipy_interval(k, n, confidence):
    tail = 0.5 * (1.0 - np.asarray(confidence, np.float64))
    k, n = np.asarray(k, np.float64), np.asarray(n, np.float64)
    with np.errstate(all="ignore"):
        lower = np.where(k == 0, 0.0, scipy.stats.beta.ppf(tail, k, n - k + 1))
        upper = np.where(k == n, 1.0, scipy.stats.beta.ppf(1.0 - tail, k + 1, n - k))
    return lower, upper


def test_clopper_pearson_matches_scipy():
    pairs = [(k, n) for n in (1, 2, 5, 10, 37, 100, 1000, 2000) for k in sorted({0, 1, 2, n // 3, n // 2, n - 1, n})
             if k <= n]
    k, n = np.array(pairs, dtype=np.float64).T
    confidence = np.where(np.arange(len(k)) % 3 == 0, 0.9, 0.95)  # two confidence levels in one call
    lower, upper = CLOPPER_PEARSON(k, n, confidence)
    expected_lower, expected_upper = scipy_interval(k, n, confidence)
    np.testing.assert_allclose(np.asarray(lower), expected_lower, rtol=0, atol=1e-5)
    np.testing.assert_allclose(np.asarray(upper), expected_upper, rtol=0, atol=1e-5)
    assert np.all(np.asarray(lower) <= k / n) and np.all(np.asarray(upper) >= k / n)
    assert np.all(np.asarray(lower)[k == 0] == 0.0) and np.all(np.asarray(upper)[k == n] == 1.0)
    # k = 0 of n = 1000 at 95%: upper = 1 - 0.025^(1/n), about 3.7 / n ("rule of three")
    index = pairs.index((0, 1000))
    assert confidence[index] == 0.95
    np.testing.assert_allclose(float(upper[index]), 1.0 - 0.025 ** (1.0 / 1000), atol=1e-6)


def known_costs():
    """(100,): 1..100 with entry 0 (cost 1.0) replaced by NaN."""
    return jnp.arange(1.0, 101.0).at[0].set(jnp.nan)


def test_cost_statistics_on_a_known_array():
    stats = COST_STATISTICS(known_costs(), 90.0)
    reference = np.arange(2.0, 101.0)  # the non-NaN costs
    assert int(stats.failure_count) == 10 and int(stats.num_samples) == 99 and int(stats.nan_count) == 1
    assert float(stats.failure_rate) == pytest.approx(10 / 99)
    expected_lower, expected_upper = scipy_interval(10, 99, 0.95)
    assert float(stats.failure_rate_ci_low) == pytest.approx(float(expected_lower), abs=1e-5)
    assert float(stats.failure_rate_ci_high) == pytest.approx(float(expected_upper), abs=1e-5)
    assert float(stats.mean_cost) == pytest.approx(reference.mean())
    assert float(stats.std_cost) == pytest.approx(reference.std(), rel=1e-6)
    assert float(stats.min_cost) == 2.0 and float(stats.max_cost) == 100.0
    for q in (25, 50, 75, 90, 95, 99):
        assert float(getattr(stats, f"p{q}_cost")) == pytest.approx(np.percentile(reference, q), rel=1e-6)
    for value in stats:
        assert np.isfinite(float(value))


def test_failure_is_strictly_above_the_level():
    stats = COST_STATISTICS(known_costs(), 91.0)  # 91 itself is not a failure
    assert int(stats.failure_count) == 9
    stats = COST_STATISTICS(known_costs(), 100.0)  # no failures: the interval starts at 0
    assert int(stats.failure_count) == 0 and float(stats.failure_rate_ci_low) == 0.0
    assert float(stats.failure_rate_ci_high) == pytest.approx(1.0 - 0.025 ** (1.0 / 99), abs=1e-5)


def test_repair_verdict_needs_disjoint_intervals():
    def rate(p, low, high):
        return {"failure_rate": p, "failure_rate_ci": [low, high]}

    initial = rate(0.153, 0.131, 0.177)  # grasp_box theta0 on 1000 test samples
    assert repair_verdict(initial, rate(1.0, 0.996, 1.0))["verdict"] == "worse"
    assert repair_verdict(initial, rate(0.072, 0.057, 0.090))["verdict"] == "better"
    assert repair_verdict(initial, rate(0.130, 0.110, 0.152))["verdict"] == "unclear"  # overlap
    assert repair_verdict(initial, rate(0.190, 0.177, 0.205))["verdict"] == "unclear"  # they touch
    v = repair_verdict(initial, rate(0.5, 0.4, 0.6))
    assert (v["initial_failure_rate"], v["repaired_failure_rate"]) == (0.153, 0.5) and v["rule"]


def test_policy_evaluator_in_batches_equals_one_batch():
    """evaluation.batch_size loops over batches (the last one padded); the costs are unchanged."""
    from envs import make_task
    from pipeline.config import ConfigError, load_config
    from pipeline.evaluator import PolicyEvaluator
    from toy_task import register_toy_task

    task = make_task(register_toy_task())
    theta = np.asarray(task.init_theta(jax.random.key(0), 1))[0]
    phis = np.asarray(task.sample_phi(jax.random.key(1), 11))
    whole = PolicyEvaluator(task, num_failures=4, num_test=7)
    batched = PolicyEvaluator(task, num_failures=4, num_test=7, batch_size=3)  # 3 + 3 + 1 padded
    # 3 threads, shards of 4 (the last padded with one copy), each in batches of 3 + 1 padded
    sharded = PolicyEvaluator(task, num_failures=4, num_test=7, batch_size=3, workers=3)
    assert sharded.shard_size == 4
    for evaluator in (batched, sharded):
        for a, b in zip(whole.costs(theta, phis[:4], phis[4:]), evaluator.costs(theta, phis[:4], phis[4:])):
            assert a.shape == b.shape
            np.testing.assert_allclose(a, b, rtol=1e-5)
    np.testing.assert_allclose(batched.failure_costs(theta, phis[:4]), whole.failure_costs(theta, phis[:4]),
                               rtol=1e-5)
    with pytest.raises(ConfigError, match="evaluation.batch_size"):
        load_config("power14", ["evaluation.batch_size=-1"])
    with pytest.raises(ConfigError, match="evaluation.workers must be > 0"):
        load_config("power14", ["evaluation.workers=0"])


def test_per_policy_grid_and_shared_policy_batch_equal_the_flat_batch():
    """envs.task.per_policy_cost_grid and shared_policy_batch (one policy per batch, for network
    policies) give the same costs as cost_batch over the pairs, through pairwise_costs and
    Task.policy_costs."""
    import dataclasses

    from envs import make_task
    from envs.task import per_policy_cost_grid, shared_policy_batch
    from radium_core.logdensity import pairwise_costs
    from toy_task import register_toy_task

    flat = make_task(register_toy_task())
    per_policy = dataclasses.replace(flat, cost_grid=per_policy_cost_grid(flat.cost),
                                     policy_batch=shared_policy_batch(flat.cost))
    thetas = flat.init_theta(jax.random.key(2), 3)
    phis = flat.sample_phi(jax.random.key(3), 5)
    want = np.array([[float(flat.cost(t, p)) for p in phis] for t in thetas])
    for task in (flat, per_policy):
        np.testing.assert_allclose(pairwise_costs(task, thetas, phis), want, rtol=1e-6)
        np.testing.assert_allclose(task.policy_costs(thetas[1], phis), want[1], rtol=1e-6)


def test_the_run_summary_warns_when_the_repair_made_things_worse():
    from rich.console import Console

    from pipeline.progress import print_summary

    def rate(p, low, high):
        return {"failure_rate": p, "failure_rate_ci": [low, high], "mean_cost": 0.0,
                "p99_cost": 0.0, "max_cost": 0.0}

    initial, repaired = rate(0.153, 0.131, 0.177), rate(1.0, 0.996, 1.0)
    summary = {"task": "grasp_box", "method": "r1", "seed": 0, "run_id": "x", "initial": initial,
               "repaired": repaired, "repair_verdict": repair_verdict(initial, repaired),
               "failure_set": {"failures": 0, "size": 5, "mean_pairwise_distance": 1.0},
               "failure_level": 0.003, "wall_time_seconds": 1.0, "run_dir": "runs/x"}
    console = Console(record=True, width=200)
    print_summary(console, summary)
    assert "warning: the repaired policy fails more often than the initial one" in console.export_text()
    summary["repaired"] = rate(0.072, 0.057, 0.090)
    summary["repair_verdict"] = repair_verdict(initial, summary["repaired"])
    console = Console(record=True, width=200)
    print_summary(console, summary)
    text = console.export_text()
    assert "repair: better" in text and "warning" not in text
