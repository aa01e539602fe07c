"""Behaviour cloning of a driving policy: minibatch Adam on the scaled MSE to expert actions.

Why: the highway and intersection pretrainers fit the same CNN to (image, speed) -> expert
[a, delta] labels; one jitted update and epoch loop, each caller keeps its own data and keys.
"""

from __future__ import annotations

from typing import Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np
import optax

Array = jax.Array


def fit_actions(predict: Callable, theta: Array, opt: optax.GradientTransformation, opt_state,
                data: tuple, action_scale: Sequence[float], epoch_keys: Sequence,
                batch: int) -> tuple[Array, object, list[list[float]]]:
    """One epoch per key of `epoch_keys`: a random permutation of the examples (from that key),
    then full minibatches of `batch` (the remainder is skipped), each an Adam step on
    mean(((predict(theta, *inputs) - labels) / action_scale)^2).

    predict(theta, *inputs) -> (batch, action_dim) for inputs shaped (batch, ...); data =
    (*inputs, labels) with one row per example. Returns (theta, opt_state, losses per epoch)."""
    *inputs, labels = data
    scale = jnp.asarray(action_scale)

    def loss_fn(th, xs, y):
        return jnp.mean(((predict(th, *xs) - y) / scale) ** 2)

    @jax.jit
    def update(th, st, xs, y):
        loss, g = jax.value_and_grad(loss_fn)(th, xs, y)
        upd, st = opt.update(g, st, th)
        return optax.apply_updates(th, upd), st, loss

    n = labels.shape[0]
    losses = []
    for key in epoch_keys:
        perm = np.asarray(jax.random.permutation(key, n))
        epoch = []
        for i in range(0, n - batch + 1, batch):
            idx = perm[i:i + batch]
            theta, opt_state, loss = update(theta, opt_state, tuple(x[idx] for x in inputs),
                                            labels[idx])
            epoch.append(float(loss))
        losses.append(epoch)
    return theta, opt_state, losses
