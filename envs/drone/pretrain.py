"""theta0 of the drone tasks: DAgger behaviour cloning from a privileged potential-field expert,
domain randomised over the phi prior (the paper's pretraining; a cheaper expert than gradient MPC).

Why: the CNN must learn to fly to the pad around trees it only sees in its camera images; the
expert knows tree positions, velocities and the wind. Labels are the expert's bounded actions.
"""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import numpy as np
import optax

from envs.drone.scene import TREE_RADIUS, WALL_Y
from envs.drone.task import (GOAL, TASKS, DroneConfig, drone_network, landing_cost,
                             policy_action, rollout, sample_phi, split_phi)
from envs.render import RenderConfig

A_MAX = 1.9  # expert actions stay inside 2 tanh(.)'s range


def expert_action(state, trees, tree_vel, wind):
    """Heading search: of 41 headings around the pad's bearing pick the cheapest (deviation from
    the bearing and from the current yaw, plus a penalty where a 2.5 m straight probe passes
    within 0.4 m of a tree predicted along its velocity, or of a wall); fly it, wind compensated.
    -> (v, yaw_rate) (2,)."""
    p, yaw = state[:2], state[3]
    to_goal = jnp.asarray(GOAL[:2], p.dtype) - p
    dist = jnp.sqrt(jnp.sum(to_goal ** 2) + 1e-9)
    bearing = jnp.arctan2(to_goal[1], to_goal[0])
    offsets = jnp.linspace(-1.5, 1.5, 41)
    heads = bearing + offsets                                        # (K,)
    s = jnp.linspace(0.2, 2.5, 12)                                   # probe arc lengths (S,)
    s = jnp.minimum(s, dist)
    tau = s / 1.5
    qx = p[0] + jnp.cos(heads)[:, None] * s[None]                    # (K, S)
    qy = p[1] + jnp.sin(heads)[:, None] * s[None]
    cx = trees[:, 0][:, None, None] + tree_vel[:, 0][:, None, None] * tau   # (n, 1, S)
    cy = trees[:, 1][:, None, None] + tree_vel[:, 1][:, None, None] * tau
    clear_tree = jnp.min(jnp.sqrt((qx - cx) ** 2 + (qy - cy) ** 2) - TREE_RADIUS, axis=(0, 2))
    clear_wall = jnp.min(WALL_Y - 0.25 - jnp.abs(qy), axis=1)
    clear = jnp.minimum(clear_tree, clear_wall)                      # (K,)
    dev_yaw = jnp.arctan2(jnp.sin(heads - yaw), jnp.cos(heads - yaw))
    score = jnp.abs(offsets) + 0.3 * jnp.abs(dev_yaw) + 50.0 * jax.nn.relu(0.45 - clear)
    k = jnp.argmin(score)
    head, margin = heads[k], clear[k]
    speed = jnp.minimum(jnp.minimum(1.6, 1.5 * dist + 0.3), 0.6 + 2.0 * jnp.maximum(margin, 0.0))
    u = speed * jnp.stack([jnp.cos(head), jnp.sin(head)]) - wind
    err = jnp.arctan2(u[1], u[0]) - yaw
    err = jnp.arctan2(jnp.sin(err), jnp.cos(err))
    v = jnp.sqrt(jnp.sum(u ** 2) + 1e-9) * jnp.maximum(jnp.cos(err), 0.0)
    return jnp.stack([jnp.clip(v, 0.0, A_MAX), jnp.clip(4.0 * err, -A_MAX, A_MAX)])


def _episode_fn(cfg: DroneConfig, net):
    """(theta, phi, key, beta) -> trajectory; each step runs the expert with probability beta,
    else the learner; aux = (expert label (2,), extra (5,), valid ())."""
    def run(theta, phi, key, beta):
        _, tree_vel, wind = split_phi(cfg, phi)

        def act(t, image, extra, carry):
            a_exp = expert_action(carry.state, carry.trees, tree_vel, wind)
            a_pol = policy_action(net, theta, image, extra)
            use_exp = jax.random.uniform(jax.random.fold_in(key, t)) < beta
            return jnp.where(use_exp, a_exp, a_pol), (a_exp, extra, ~carry.done)
        traj = rollout(cfg, act, phi)
        traj["cost"] = landing_cost(traj["reward"], traj["state"][-1])
        return traj
    return run


def _images(cfg: DroneConfig, traj):
    depth = traj["camera_depth"][..., None] / cfg.render.max_dist
    return jnp.concatenate([depth, traj["camera_rgb"]], axis=-1)


def evaluate(cfg: DroneConfig, run, theta, key, n: int, beta: float = 0.0, batch: int = 50):
    """Costs (n,) of n fresh prior draws; run = jit(vmap(_episode_fn(...))); beta 0: the learner
    alone, 1: the expert alone."""
    phis = sample_phi(cfg, key, n)
    keys = jax.random.split(jax.random.fold_in(key, 1), n)
    pad = -n % batch  # repeat the first draws so every call has the compiled batch size
    phis, keys = jnp.concatenate([phis, phis[:pad]]), jnp.concatenate([keys, keys[:pad]])
    costs = [np.asarray(run(theta, phis[i:i + batch], keys[i:i + batch], beta)["cost"])
             for i in range(0, n + pad, batch)]
    return np.concatenate(costs)[:n]


def pretrain(task_name: str, key, quick: bool = False):
    """-> (theta0 (83619,) float32, info). quick: a seconds-long smoke version (tiny budgets)."""
    n_trees, n_moving = TASKS[task_name]
    if quick:
        cfg = DroneConfig(task_name, n_trees, n_moving, horizon=4,
                          render=RenderConfig(march_steps=8, shadow_steps=0, max_dist=50.0))
        iters, episodes, epochs, batch, n_eval = 1, 4, 1, 8, 4
    else:
        cfg = DroneConfig(task_name, n_trees, n_moving)
        iters, episodes, epochs, batch, n_eval = 3, 48, 5, 64, 200
    net = drone_network()
    key, k_init = jax.random.split(key)
    theta = net.init(k_init)
    opt = optax.adam(1e-3)
    opt_state = opt.init(theta)
    run = jax.jit(jax.vmap(_episode_fn(cfg, net), in_axes=(None, 0, 0, None)))

    def loss_fn(th, images, extras, labels):
        pred = jax.vmap(lambda im, ex: policy_action(net, th, im, ex))(images, extras)
        return jnp.mean(jnp.sum((pred - labels) ** 2, axis=-1))

    @jax.jit
    def train_step(th, state, images, extras, labels):
        loss, grad = jax.value_and_grad(loss_fn)(th, images, extras, labels)
        updates, state = opt.update(grad, state, th)
        return optax.apply_updates(th, updates), state, loss

    data = {"image": [], "extra": [], "label": []}
    loss, steps, start, history = float("nan"), 0, time.time(), []
    for it in range(iters):
        beta = 1.0 if it == 0 else 0.5 ** it
        key, k_phi, k_ep = jax.random.split(key, 3)
        phis = sample_phi(cfg, k_phi, episodes)
        traj = run(theta, phis, jax.random.split(k_ep, episodes), beta)
        label, extra, valid = (np.asarray(a) for a in traj["aux"])
        mask = valid.reshape(-1)
        frames = np.asarray(_images(cfg, traj))                      # (E, T, H, W, 4)
        data["image"].append(frames.reshape((-1,) + frames.shape[2:])[mask].astype(np.float16))
        data["extra"].append(extra.reshape(-1, 5)[mask])
        data["label"].append(label.reshape(-1, 2)[mask])
        images = np.concatenate(data["image"])
        extras, labels = np.concatenate(data["extra"]), np.concatenate(data["label"])
        rng = np.random.default_rng(it)
        for _ in range(epochs):
            order = rng.permutation(len(images))
            for i in range(0, len(order) - batch + 1, batch):
                idx = order[i:i + batch]
                theta, opt_state, loss_j = train_step(
                    theta, opt_state, jnp.asarray(images[idx], jnp.float32),
                    jnp.asarray(extras[idx]), jnp.asarray(labels[idx]))
                steps += 1
        loss = float(loss_j)
        history.append({"iteration": it, "beta": beta, "samples": int(len(images)), "loss": loss,
                        "rollout_mean_cost": float(np.mean(np.asarray(traj["cost"]))),
                        "wall_s": round(time.time() - start, 1)})
        print(history[-1], flush=True)
    key, k_eval = jax.random.split(key)
    costs = evaluate(cfg, run, theta, k_eval, n_eval, batch=episodes)
    n_expert = min(n_eval, 2 * episodes)
    expert_costs = evaluate(cfg, run, theta, k_eval, n_expert, 1.0, batch=episodes)
    info = {
        "method": "DAgger behaviour cloning from a privileged potential-field expert "
                  "(tree positions 0.5 s ahead, wind compensation), domain randomised over phi",
        "task": task_name, "quick": quick, "iterations": iters, "episodes_per_iteration": episodes,
        "epochs_per_iteration": epochs, "minibatch": batch, "optimizer": "adam 1e-3",
        "samples": int(len(images)), "gradient_steps": steps, "final_train_loss": loss,
        "history": history, "eval_samples": n_eval,
        "failure_rate": float(np.mean(costs > 6.5)), "mean_cost": float(np.mean(costs)),
        "expert_eval_samples": n_expert, "expert_failure_rate": float(np.mean(expert_costs > 6.5)),
        "expert_mean_cost": float(np.mean(expert_costs)), "wall_s": round(time.time() - start, 1),
        "theta_size": int(net.size),
    }
    return np.asarray(theta, np.float32), info
