"""Test-set statistics of a policy: failure rate with an exact binomial interval, cost summaries.

The paper's metrics (failure rate on 1,000 i.i.d. prior phis, mean and p99/max cost) in pure
JAX, so they can run on-device next to the batched cost evaluation.
"""

from __future__ import annotations

from typing import Any, Mapping, NamedTuple

import jax
import jax.numpy as jnp
from jax.scipy.special import betainc

Array = jax.Array

_BISECTION_STEPS = 40  # interval width 2^-40: far below float32 resolution of the CDF


def _beta_quantile(probability: Array, a: Array, b: Array) -> Array:
    """x with I_x(a, b) = probability, by bisection on the regularized incomplete beta function."""

    def halve(_, bounds):
        low, high = bounds
        mid = 0.5 * (low + high)
        below = betainc(a, b, mid) < probability
        return jnp.where(below, mid, low), jnp.where(below, high, mid)

    low, high = jax.lax.fori_loop(0, _BISECTION_STEPS, halve,
                                  (jnp.zeros_like(probability), jnp.ones_like(probability)))
    return 0.5 * (low + high)


def clopper_pearson(k, n, confidence: float = 0.95) -> tuple[Array, Array]:
    """Exact (Clopper-Pearson) interval for a binomial rate with k successes in n trials.

    lower = Beta^-1(a/2; k, n-k+1) (0 when k = 0), upper = Beta^-1(1-a/2; k+1, n-k) (1 when k = n),
    a = 1 - confidence. Broadcasts over arrays of k, n and confidence. Float32 bisection on
    betainc: within 1e-5 of scipy for n <= ~2000 (~2e-5 at n = 5000, betainc's float32 error).
    """
    k, n, confidence = jnp.broadcast_arrays(*(jnp.asarray(v, dtype=jnp.float32) for v in (k, n, confidence)))
    tail = 0.5 * (1.0 - confidence)
    # Safe parameters (> 0) where the edge cases make the Beta degenerate; those entries are overwritten.
    lower = _beta_quantile(tail, jnp.maximum(k, 1.0), jnp.maximum(n - k + 1.0, 1.0))
    upper = _beta_quantile(1.0 - tail, k + 1.0, jnp.maximum(n - k, 1.0))
    lower = jnp.where(k <= 0, 0.0, lower)
    upper = jnp.where(k >= n, 1.0, upper)
    return lower, upper


class CostStatistics(NamedTuple):
    """Summary of test-set costs `(m,)` of one policy; NaN costs are excluded and counted."""

    failure_rate: Array  # fraction of (non-NaN) costs with J > J* (strict)
    failure_count: Array
    failure_rate_ci_low: Array  # 95% Clopper-Pearson
    failure_rate_ci_high: Array
    mean_cost: Array
    std_cost: Array
    min_cost: Array
    max_cost: Array
    p25_cost: Array
    p50_cost: Array
    p75_cost: Array
    p90_cost: Array
    p95_cost: Array
    p99_cost: Array
    num_samples: Array  # non-NaN costs
    nan_count: Array


def cost_statistics(costs: Array, failure_level: float) -> CostStatistics:
    """Failure rate (strict J > J*) with its 95% exact interval and cost percentiles of `costs: (m,)`.

    NaN-robust: NaN costs (not expected by the task contract) are left out of every statistic
    and reported as nan_count; +inf costs count as failures.
    """
    costs = jnp.ravel(jnp.asarray(costs, dtype=jnp.float32))
    is_nan = jnp.isnan(costs)
    num_samples = jnp.sum(~is_nan)
    failure_count = jnp.sum(~is_nan & (costs > failure_level))
    ci_low, ci_high = clopper_pearson(failure_count, num_samples)
    p25, p50, p75, p90, p95, p99 = jnp.nanpercentile(costs, jnp.array([25.0, 50.0, 75.0, 90.0, 95.0, 99.0]))
    return CostStatistics(
        failure_rate=failure_count / jnp.maximum(num_samples, 1),
        failure_count=failure_count,
        failure_rate_ci_low=ci_low,
        failure_rate_ci_high=ci_high,
        mean_cost=jnp.nanmean(costs),
        std_cost=jnp.nanstd(costs),
        min_cost=jnp.nanmin(costs),
        max_cost=jnp.nanmax(costs),
        p25_cost=p25, p50_cost=p50, p75_cost=p75, p90_cost=p90, p95_cost=p95, p99_cost=p99,
        num_samples=num_samples,
        nan_count=jnp.sum(is_nan),
    )


def repair_verdict(initial: Mapping[str, Any], repaired: Mapping[str, Any]) -> dict[str, Any]:
    """Did the repair change the test failure rate? initial, repaired: {"failure_rate": p,
    "failure_rate_ci": (low, high)} (host floats); "better" / "worse" where the two 95% intervals
    do not overlap, else "unclear".

    Why: the same test set scores both policies, so disjoint intervals are a conservative sign
    of a real change; a run whose repair made the policy fail more often says so at its end,
    in summary.json, MLflow and the hardware bundle, before anyone deploys it."""
    (i_low, i_high), (r_low, r_high) = initial["failure_rate_ci"], repaired["failure_rate_ci"]
    verdict = "better" if r_high < i_low else "worse" if r_low > i_high else "unclear"
    return {"verdict": verdict, "initial_failure_rate": initial["failure_rate"],
            "repaired_failure_rate": repaired["failure_rate"],
            "rule": "better / worse: the 95% Clopper-Pearson intervals of the test failure rate "
                    "do not overlap; unclear: they overlap"}
