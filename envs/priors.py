"""Prior log-densities shared by tasks (one home each): smoothed uniform and Gaussian."""

from __future__ import annotations

import jax
import jax.numpy as jnp


def smoothed_uniform_logpdf(x, lower, upper, sharpness: float):
    """sum_i log sigmoid(b (x_i - lo_i)) + log sigmoid(b (hi_i - x_i)): a soft box, unnormalised."""
    return jnp.sum(jax.nn.log_sigmoid(sharpness * (x - lower))
                   + jax.nn.log_sigmoid(sharpness * (upper - x)))


def gaussian_logpdf(x, mean, std):
    """Independent normal log-density, normalised, summed over entries."""
    z = (x - mean) / std
    return jnp.sum(-0.5 * z * z - jnp.log(std) - 0.5 * jnp.log(2.0 * jnp.pi))


def uniform_sample(key, n: int, lower, upper):
    """(n, d) uniform draws inside [lower, upper]."""
    lower = jnp.asarray(lower, jnp.float32)
    upper = jnp.asarray(upper, jnp.float32)
    u = jax.random.uniform(key, (n,) + lower.shape, dtype=jnp.float32)
    return lower + u * (upper - lower)


def gaussian_sample(key, n: int, mean, std, dim: int):
    """(n, dim) normal draws."""
    return mean + std * jax.random.normal(key, (n, dim), dtype=jnp.float32)


def block_mean_gaussian_logpdf(theta, theta0, layout, scale: float = 1.0):
    """The vision policies' prior around theta0: mean over the layout's weight arrays
    of the mean over entries of log N(theta - theta0; 0, scale^2) (a "block mean", so a 50k-weight
    network's prior does not swamp the cost term). layout: envs.policies.ParamLayout or sizes."""
    sizes = layout.sizes if hasattr(layout, "sizes") else tuple(layout)
    z = (theta - theta0) / scale
    per_entry = -0.5 * z * z - jnp.log(scale) - 0.5 * jnp.log(2.0 * jnp.pi)
    total, start = 0.0, 0
    for n in sizes:
        total = total + jnp.mean(per_entry[..., start:start + n], axis=-1)
        start += n
    return total / len(sizes)
