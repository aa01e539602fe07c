"""Pretraining of the grasp U-Net: supervised regression on rendered examples, MSE on
the affordance image plus (0.1 x) MSE on the two finger positions, Adam 1e-3, minibatch 32.

Why: theta0 of grasp_box / grasp_mug. The reference trains 1600 examples each of mug, bowl and
box for 1000 epochs on a GPU; to train on a laptop's CPU with ~1/1000 of its gradient steps this
deviates: each task trains on its own object only, on TRAIN_EXAMPLES = 800 draws from the phi
prior itself (the reference's set is wider: position N(0, 0.2^2), rotation N(pi/2, (pi/2)^2); on that set
the mug's U-Net stayed at the mean-image level for 5 epochs, measured), for at most MAX_EPOCHS.
The mask's output bias starts at logit(0.02) (most pixels' affordance is ~0): the box then needed
~5x fewer epochs (measured). The finger loss is weighted 0.1 (the reference: 1) so its ~0.08 m^2 does not
outweigh the ~0.005 affordance MSE in the shared encoder (no gain measured over 4 mug epochs).
Training stops after the first epoch whose failure rate on VALIDATION_SIZE prior draws is <=
TARGET_FAILURE (theta0 must leave room for repair); the reported failure rate is measured on
TEST_SIZE fresh prior draws.
"""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import numpy as np
import optax

from envs.grasp import scene as gs
from envs.grasp.task import (KINDS, PHI_MEAN, PHI_STD, FAILURE_LEVEL, affordance_mse,
                              policy_network, predict)

TRAIN_EXAMPLES = 800
MAX_EPOCHS = 40            # a cap; the shipped weights' record in envs/weights/ says when each stopped
BATCH = 32
FINGER_WEIGHT = 0.1           # loss = MSE(affordance) + FINGER_WEIGHT MSE(fingers); the reference: 1
LEARNING_RATE = 1e-3
TARGET_FAILURE = 0.2
VALIDATION_SIZE = 200
TEST_SIZE = 256
OUTPUT_PRIOR = 0.02           # initial sigmoid output (mean affordance is ~0.02)
TRAIN_MEAN = PHI_MEAN         # the reference's: position N(0, 0.2^2), rotation N(pi/2, (pi/2)^2); see above
TRAIN_STD = PHI_STD


def _draw(key, n: int, mean, std) -> jnp.ndarray:
    return jnp.asarray(mean) + jnp.asarray(std) * jax.random.normal(key, (n, 4), jnp.float32)


def render_examples(kind: str, phi: jnp.ndarray, cfg, chunk: int = 50):
    """(depth (n, H, W), affordance (n, H, W), fingers (n, 6)) for phi (n, 4), in chunks."""
    one = jax.jit(jax.vmap(lambda p: (*gs.observe(kind, p, cfg), gs.fingers(kind, p))))
    parts = [one(phi[i:i + chunk]) for i in range(0, phi.shape[0], chunk)]
    return tuple(np.concatenate([np.asarray(p[k]) for p in parts]) for k in range(3))


def _init_theta(net, key) -> jnp.ndarray:
    """Default init, but the mask's output bias at logit(OUTPUT_PRIOR): the affordance is ~0 on
    most pixels, so training does not spend its first epochs pulling 0.5 down to 0."""
    params = net.layout.unflatten(net.init(key))
    logit = float(np.log(OUTPUT_PRIOR / (1.0 - OUTPUT_PRIOR)))
    params["dec2/b"] = jnp.full_like(params["dec2/b"], logit)
    return net.layout.flatten(params)


def pretrain(task_name: str, key, quick: bool = False) -> tuple[np.ndarray, dict]:
    """(theta0 (266247,) float32, info) for `task_name`; quick: a seconds-long tiny run."""
    if task_name not in KINDS:
        raise ValueError(f"unknown grasp task {task_name!r}; known: {', '.join(KINDS)}")
    kind, net = KINDS[task_name], policy_network()
    cfg = gs.render_config(kind, march_steps=16) if quick else gs.render_config(kind)
    n_train, epochs = (4, 1) if quick else (TRAIN_EXAMPLES, MAX_EPOCHS)
    n_val, n_test = (4, 4) if quick else (VALIDATION_SIZE, TEST_SIZE)
    batch = 4 if quick else BATCH
    k_init, k_train, k_val, k_test, k_shuffle = jax.random.split(key, 5)
    start = time.time()
    train = render_examples(kind, _draw(k_train, n_train, TRAIN_MEAN, TRAIN_STD), cfg)
    val = render_examples(kind, _draw(k_val, n_val, PHI_MEAN, PHI_STD), cfg)
    render_s = time.time() - start

    def losses(theta, depth, aff, fingers):
        mask, head = jax.vmap(lambda d: predict(net, theta, d))(depth)
        return jnp.mean((mask - aff) ** 2), jnp.mean((head - fingers) ** 2)

    def loss(theta, depth, aff, fingers):
        la, lf = losses(theta, depth, aff, fingers)
        return la + FINGER_WEIGHT * lf, (la, lf)

    opt = optax.adam(LEARNING_RATE)

    @jax.jit
    def step(theta, state, depth, aff, fingers):
        (_, aux), grad = jax.value_and_grad(loss, has_aux=True)(theta, depth, aff, fingers)
        updates, state = opt.update(grad, state, theta)
        return optax.apply_updates(theta, updates), state, aux

    per_image = jax.jit(lambda theta, depth, aff: jax.vmap(
        lambda d, a: affordance_mse(a, predict(net, theta, d)[0]))(depth, aff))

    def costs(theta, data):
        return np.concatenate([np.asarray(per_image(theta, data[0][i:i + 100], data[1][i:i + 100]))
                               for i in range(0, data[0].shape[0], 100)])

    theta = _init_theta(net, k_init)
    state = opt.init(theta)
    history, steps, last = [], 0, (float("nan"), float("nan"))
    for epoch in range(epochs):
        order = np.asarray(jax.random.permutation(jax.random.fold_in(k_shuffle, epoch), n_train))
        acc = []
        for i in range(0, n_train - batch + 1, batch):
            idx = order[i:i + batch]
            theta, state, aux = step(theta, state, train[0][idx], train[1][idx], train[2][idx])
            acc.append([float(a) for a in aux])
            steps += 1
        last = tuple(np.mean(acc, axis=0))
        val_fail = float(np.mean(costs(theta, val) > FAILURE_LEVEL))
        history.append({"epoch": epoch + 1, "affordance_mse": last[0], "fingers_mse": last[1],
                        "validation_failure_rate": val_fail, "wall_s": time.time() - start})
        if not quick:
            print(f"{task_name} epoch {epoch + 1}: affordance {last[0]:.5f} fingers {last[1]:.5f} "
                  f"val failure {val_fail:.3f} ({time.time() - start:.0f} s)", flush=True)
        if val_fail <= TARGET_FAILURE:
            break
    test = render_examples(kind, _draw(k_test, n_test, PHI_MEAN, PHI_STD), cfg)
    test_costs = costs(theta, test)
    info = {
        "task": task_name, "object": kind, "method": "supervised regression on rendered examples "
        "(MSE affordance + MSE fingers), Adam, early stop at a validation failure rate",
        "train_examples": n_train, "train_distribution": {"mean": list(TRAIN_MEAN),
                                                          "std": list(TRAIN_STD)},
        "epochs": len(history), "max_epochs": epochs, "steps": steps, "batch": batch,
        "learning_rate": LEARNING_RATE, "target_validation_failure": TARGET_FAILURE,
        "validation_size": n_val, "final_affordance_mse": float(last[0]),
        "final_fingers_mse": float(last[1]), "finger_weight": FINGER_WEIGHT,
        "final_training_loss": float(last[0] + FINGER_WEIGHT * last[1]),
        "test_size": n_test, "test_failure_rate": float(np.mean(test_costs > FAILURE_LEVEL)),
        "test_mean_cost": float(np.mean(test_costs)), "test_max_cost": float(np.max(test_costs)),
        "failure_level": FAILURE_LEVEL, "render_march_steps": cfg.march_steps,
        "render_s": render_s, "wall_s": time.time() - start, "history": history,
        "size": int(net.size),
    }
    return np.asarray(theta, np.float32), info
