"""Smooth stand-ins for min, max, norm and clip, shared by tasks (one home each).

Why: costs built from hard min / max / norms have zero or undefined gradients exactly where the
sampler needs them; these keep every gradient finite (float32, NaN-free at distance 0).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def softmin(x, sharpness: float, axis=None):
    """-(1/b) logsumexp(-b x) over `axis` (all by default): <= min(x), within log(count)/b of it."""
    return -jax.nn.logsumexp(-sharpness * x, axis=axis) / sharpness


def softmax(x, sharpness: float, axis=None):
    """(1/b) logsumexp(b x) over `axis`: >= max(x), within log(count)/b of it."""
    return jax.nn.logsumexp(sharpness * x, axis=axis) / sharpness


def safe_norm(x, eps: float = 1e-6, axis: int = -1):
    """sqrt(|x|^2 + eps) over `axis`: a Euclidean norm whose gradient stays finite at x = 0."""
    return jnp.sqrt(jnp.sum(x * x, axis=axis) + eps)


def softclip(x, lower, upper, sharpness: float):
    """x squashed smoothly into [lo, hi]: lo + softplus(b (x - lo)) / b - softplus(b (x - hi)) / b.

    Identity well inside the interval (up to log(2)/b at its edges), saturating outside it."""
    return (lower + jax.nn.softplus(sharpness * (x - lower)) / sharpness
            - jax.nn.softplus(sharpness * (x - upper)) / sharpness)
