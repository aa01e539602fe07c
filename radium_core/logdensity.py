"""Population log-densities of RADIUM: ELU potentials, tempered repair and failure posteriors.

Every log-density here maps a population `x: (chains, dim)` to `(chains,)` and is SEPARABLE
(row i depends only on x[i]), so one reverse pass over `fn(x).sum()` gives every chain's
gradient at once; `value_and_grad_per_chain` packages that contract for the samplers.
"""

from __future__ import annotations

from typing import Any, Callable

import jax
import jax.numpy as jnp

Array = jax.Array
PopulationLogdensity = Callable[[Array], Array]  # (chains, dim) -> (chains,)


def failure_potential(cost: Array, failure_level: float, scale: float) -> Array:
    """Failure log-likelihood -L * elu(J* - J): a linear pull toward J > J*, a bonus < L beyond.

    Paper eq. (failure_logprob_basic) with the reference code's scale L; elementwise. A
    non-finite cost gives -inf, so no chain moves there: the bonus saturates at L as J grows, so
    J = inf would score as a plain failure here while every repair chain meets -inf there.
    """
    return jnp.where(jnp.isfinite(cost), -scale * jax.nn.elu(failure_level - cost), -jnp.inf)


def repair_potential(cost: Array, failure_level: float, scale: float) -> Array:
    """Repair log-likelihood -L * elu(J - J*): a linear penalty for failures, a bonus < L for margin.

    Paper eq. (repair_logprob_basic) with the reference code's scale L; elementwise.
    """
    return -scale * jax.nn.elu(cost - failure_level)


def make_gaussian_logprior(center: Array, coordinate_scale: Array) -> Callable[[Array], Array]:
    """`fn(theta: (d,)) -> ()`: -1/2 sum_i ((theta_i - center_i) / scale_i)^2, a Gaussian around
    `center` summed (not averaged) over coordinates, so its hold on theta grows with the dimension.

    Multiplied by a prior weight w it is N(center, diag(scale^2) / w) up to a constant.
    """
    center = jnp.asarray(center, jnp.float32)
    coordinate_scale = jnp.asarray(coordinate_scale, jnp.float32)

    def gaussian_logprior(theta: Array) -> Array:
        z = (theta - center) / coordinate_scale
        return -0.5 * jnp.sum(z * z, axis=-1)

    return gaussian_logprior


def pairwise_costs(problem: Any, thetas: Array, phis: Array) -> Array:
    """J on the full grid: `thetas: (a, dt)`, `phis: (b, dp)` -> `(a, b)`, entry [i, j] = J(theta_i, phi_j).

    Uses `problem.cost_grid` where the problem has one (not None), else ONE `problem.cost_batch`
    call on the a*b flattened pairs (batched kernels are fast on big batches).
    """
    cost_grid = getattr(problem, "cost_grid", None)
    if cost_grid is not None:
        return cost_grid(thetas, phis)
    num_thetas, num_phis = thetas.shape[0], phis.shape[0]
    theta_pairs = jnp.repeat(thetas, num_phis, axis=0)  # (a*b, dt): row i*b + j is theta_i
    phi_pairs = jnp.tile(phis, (num_thetas, 1))  # (a*b, dp): row i*b + j is phi_j
    return problem.cost_batch(theta_pairs, phi_pairs).reshape(num_thetas, num_phis)


def make_repair_logdensity(problem: Any, phis: Array, tau: float | Array, scale: float,
                           prior_weight: float | Array = 1.0) -> PopulationLogdensity:
    """Tempered repair posterior over policies, against the failure population `phis: (n, dp)`.

    fn(thetas: (c, dt)) -> (c,) = w * log p_theta0(theta_i) + tau * mean_j repair_potential(J(theta_i, phi_j));
    tau multiplies only the potential, never the prior; w = prior_weight (1: the paper's posterior).
    """

    def repair_logdensity(thetas: Array) -> Array:
        costs = pairwise_costs(problem, thetas, phis)  # (c, n)
        potential = repair_potential(costs, problem.failure_level, scale).mean(axis=1)
        return prior_weight * jax.vmap(problem.theta_logprior)(thetas) + tau * potential

    return repair_logdensity


def make_failure_logdensity(problem: Any, thetas: Array, tau: float | Array, scale: float,
                            prior_weight: float | Array = 1.0) -> PopulationLogdensity:
    """Tempered failure posterior over environments, attacking the policy population `thetas: (n, dt)`.

    fn(phis: (c, dp)) -> (c,) = w * log p_phi0(phi_i) + tau * mean_j failure_potential(J(theta_j, phi_i));
    tau multiplies only the potential, never the prior; w = prior_weight (1: the paper's posterior).
    """

    def failure_logdensity(phis: Array) -> Array:
        costs = pairwise_costs(problem, thetas, phis)  # (n, c)
        potential = failure_potential(costs, problem.failure_level, scale).mean(axis=0)
        return prior_weight * jax.vmap(problem.phi_logprior)(phis) + tau * potential

    return failure_logdensity


def value_and_grad_per_chain(logdensity_fn: PopulationLogdensity) -> Callable[[Array], tuple[Array, Array]]:
    """Per-chain values `(c,)` and gradients `(c, d)` of a separable population log-density.

    Valid only because row i of `logdensity_fn(x)` depends on x[i] alone: then d(sum)/dx[i] = d fn(x)[i]/dx[i].
    """

    def summed(position: Array) -> tuple[Array, Array]:
        values = logdensity_fn(position)
        return values.sum(), values

    def value_and_grad(position: Array) -> tuple[Array, Array]:
        (_, values), grads = jax.value_and_grad(summed, has_aux=True)(position)
        return values, grads

    return value_and_grad
