"""Pre-training of the highway policies theta0: BC + DAgger from a privileged expert (highway),
gradient descent through the simulator (highway_car, as the reference's train_gd.py).

Why: the tasks need a competent but imperfect theta0 (test failure rate between 0 and 1); both
methods randomise the other cars' waypoints over the phi prior.
"""

from __future__ import annotations

import functools
import time

import jax
import jax.numpy as jnp
import numpy as np
import optax

from envs.highway import policy as pol
from envs.highway.task import make_highway_task
from envs.policies.behaviour_cloning import fit_actions
from envs.vehicles import clip_action


def evaluate(task, theta, key, n: int, batch: int = 50) -> dict:
    """Failure rate and mean / max cost of theta on n fresh prior samples of phi."""
    phis = task.sample_phi(key, n)
    cost = jax.jit(jax.vmap(task.cost, (None, 0)))
    costs = np.concatenate([np.asarray(cost(theta, phis[i:i + batch])) for i in range(0, n, batch)])
    return {"test_n": n, "failure_rate": float(np.mean(costs > task.failure_level)),
            "mean_cost": float(np.mean(costs)), "max_cost": float(np.max(costs))}


def quick_car_overrides() -> dict:
    """The reduced highway_car used by quick pretraining and the tests: one other car just ahead,
    3 steps, 8 march steps (cheap compiles)."""
    from envs.render import RenderConfig
    return dict(render=RenderConfig(width=16, height=12, march_steps=8, shadow_steps=0,
                                    max_dist=5.0, scene_top=0.3, hard_min_march=True,
                                    hit_tol=2e-3, t_min=1e-3),
                horizon=3, others_init=((-4.9, -0.5, 0.0, 0.5),),
                nominal_waypoints=(tuple((float(i), 0.0) for i in range(6)),),
                other_colors=((0.2, 0.4, 0.9),))


@functools.lru_cache(maxsize=None)
def quick_car_task():
    """(reduced highway_car task, jitted value_and_grad of its cost w.r.t. (theta, phi)), built
    once per process: tracing the renderer's gradient takes tens of seconds, so quick
    pretraining and the tests share this one function."""
    task = make_highway_task("highway_car", theta0=pol.car_base_theta(jax.random.PRNGKey(0)),
                             **quick_car_overrides())
    return task, jax.jit(jax.value_and_grad(task.cost, argnums=(0, 1)))


def pretrain_car(key, quick: bool = False, steps: int = 100, batch: int = 1,
                 lr_mlp: float = 1e-3, lr_plan: float = 1e-3, nominal: bool = True,
                 test_n: int = 200):
    """GD through the closed loop (train_gd.py: Adam 1e-3, 100 steps against the nominal other
    cars); nominal=False trains on `batch` fresh prior phi samples per step instead. A measured
    alternative (150 steps, batch 8 prior samples, plan lr 1e-2) reached 0.5 % failures (1 / 200):
    too robust a theta0 to leave room for repair, so the research code's nominal-only recipe is the default."""
    overrides = quick_car_overrides() if quick else {}
    k_init, k_train, k_test = jax.random.split(key, 3)
    theta = pol.car_base_theta(k_init)
    if quick:
        task, grad_one = quick_car_task()
    else:
        task = make_highway_task("highway_car", theta0=theta, **overrides)
        grad_one = jax.jit(jax.value_and_grad(task.cost, argnums=(0, 1)))
    if quick:
        steps, test_n = 2, 4
    labels = jnp.concatenate([jnp.zeros(12, jnp.int32), jnp.ones(theta.shape[0] - 12, jnp.int32)])
    scale = jnp.where(labels == 0, lr_plan / lr_mlp, 1.0)
    opt = optax.adam(lr_mlp)
    state = opt.init(theta)

    grad_batch = jax.jit(jax.value_and_grad(
        lambda th, phis: jnp.mean(jax.vmap(task.cost, (None, 0))(th, phis))))

    @jax.jit
    def apply(theta, state, g):
        upd, state = opt.update(g, state, theta)
        return theta + upd * scale, state

    def update(theta, state, phis):
        if phis.shape[0] == 1:
            loss, (g, _) = grad_one(theta, phis[0])
        else:
            loss, g = grad_batch(theta, phis)
        theta, state = apply(theta, state, g)
        return theta, state, loss

    losses, t0 = [], time.time()
    for i in range(steps):
        if nominal:
            phis = jnp.asarray(task.metadata["nominal_waypoints"], jnp.float32).reshape(1, -1)
        else:
            phis = task.sample_phi(jax.random.fold_in(k_train, i), batch)
        theta, state, loss = update(theta, state, phis)
        losses.append(float(loss))
        if not quick and i % 10 == 0:
            print(f"car gd step {i} loss {loss:.4f} ({time.time() - t0:.0f} s)", flush=True)
    info = {"method": "gradient descent through the simulator (train_gd.py-like): Adam, "
                      f"lr {lr_mlp} (MLP) / {lr_plan} (plan), cost of "
                      + ("the nominal other cars" if nominal else f"{batch} prior phi samples")
                      + " per step, from the spec's base plan and a random MLP",
            "steps": steps, "batch": batch, "rollouts": steps * batch,
            "final_loss": losses[-1], "loss_trace": losses[::max(1, steps // 20)],
            "train_wall_s": time.time() - t0}
    info.update(evaluate(task, theta, k_test, test_n))
    return np.asarray(theta, np.float32), info


def pretrain(task_name: str, key, quick: bool = False):
    """(theta0 (size,), info) for `highway` or `highway_car` (see module doc)."""
    if task_name == "highway_car":
        return pretrain_car(key, quick)
    if task_name == "highway":
        return pretrain_highway(key, quick)
    raise ValueError(f"no pretraining for {task_name!r}")


if __name__ == "__main__":
    import sys

    from envs.weights import save_theta0, weights_path
    name = sys.argv[1]
    theta, info = pretrain(name, jax.random.PRNGKey(0))
    print(info)
    save_theta0(weights_path(name), theta, info)


# ---------------------------------------------------------------- highway: privileged expert + BC
EXPERT_LANES = (-6.0, -3.0, 0.0, 3.0, 6.0)   # target y (m)
EXPERT_SPEEDS = (7.0, 10.0, 13.0)            # target v (m/s)
EXPERT_HORIZON = 20                          # look-ahead steps (2 s)


def expert_control(cfg, s, target):
    """Tracking of (y*, v*): P speed control and a heading-rate steering law (raw [a, delta])."""
    y_t, v_t = target[0], target[1]
    a = 1.5 * (v_t - s[3])
    yaw_des = jnp.clip(0.2 * (y_t - s[1]), -0.25, 0.25)
    rate = 3.0 * (yaw_des - s[2])
    delta = jnp.arctan(rate * cfg.car.axle_length / jnp.maximum(s[3], 1.0))
    return jnp.stack([a, delta])


def constant_velocity_future(cfg, others, steps: int):
    """(steps, n, 4) prediction of the other cars: straight along their heading at their speed."""
    k = jnp.arange(1, steps + 1, dtype=others.dtype)[:, None] * cfg.car.dt * others[None, :, 3]
    dx, dy = k * jnp.cos(others[None, :, 2]), k * jnp.sin(others[None, :, 2])
    return others[None] + jnp.stack([dx, dy, jnp.zeros_like(dx), jnp.zeros_like(dx)], -1)


def expert_action(cfg, ego, others_future, speeds=EXPERT_SPEEDS, margin: float = 0.3):
    """Best first action over lane x speed targets, scored on a prediction of the other cars
    (others_future (H, n, 4)) with the task's reward, a safety margin and a lane-change cost."""
    from envs.highway.task import collision
    from envs import road
    targets = jnp.asarray([(y, v) for y in EXPERT_LANES for v in speeds], jnp.float32)

    def score(target):
        def step(s, others):
            s_n = road.step_car(cfg.car, s, expert_control(cfg, s, target))
            d = collision(cfg, s_n, others)
            r = (cfg.speed_reward * (s_n[0] - s[0]) / cfg.car.dt
                 + road.collision_reward(d, cfg.penalty, cfg.collision_sharpness)
                 - 5.0 * jax.nn.relu(margin - d))
            return s_n, r
        _, rs = jax.lax.scan(step, ego, others_future)
        return jnp.sum(rs) - 0.02 * jnp.abs(target[0] - ego[1])

    scores = jax.vmap(score)(targets)
    return expert_control(cfg, ego, targets[jnp.argmax(scores)])


def collect_episode(cfg, act, theta, phi, key, beta, privileged: bool = True,
                    speeds=EXPERT_SPEEDS, margin: float = 0.3):
    """One closed-loop episode executing the expert with prob. beta per step, else the policy;
    returns images (T, H, W, 4), speeds (T,), expert labels (T, 2), rewards (T,)."""
    from envs import road
    from envs.highway.task import collision, observe, others_trajectory
    others_all = others_trajectory(cfg, phi)
    pad = jnp.concatenate([others_all, jnp.repeat(others_all[-1:], EXPERT_HORIZON, 0)], 0)
    ts = jnp.linspace(0.0, 1.0, cfg.horizon)
    use_expert = jax.random.uniform(key, (cfg.horizon,)) < beta

    def step(carry, k):
        ego, done = carry
        others = others_all[k]
        depth, rgb = observe(cfg, ego, others)
        image = jnp.concatenate([(depth / cfg.render.max_dist)[..., None], rgb], -1)
        if privileged:   # the other cars' true future
            future = jax.lax.dynamic_slice_in_dim(pad, k + 1, EXPERT_HORIZON, 0)
        else:            # their current state only, extrapolated straight
            future = constant_velocity_future(cfg, others, EXPERT_HORIZON)
        u_e = expert_action(cfg, ego, future, speeds, margin)
        u_p = act(theta, depth, rgb, ego, ts[k])
        u = jnp.where(use_expert[k], u_e, u_p)
        ego_n = road.step_car(cfg.car, ego, u)
        d = collision(cfg, ego_n, others_all[k + 1])
        r = (cfg.speed_reward * (ego_n[0] - ego[0]) / cfg.car.dt
             + road.collision_reward(d, cfg.penalty, cfg.collision_sharpness))
        r = jnp.where(done, 0.0, r)
        done_n = done | (d < 0.0)
        ego_n = jnp.where(done, ego, ego_n)
        return (ego_n, done_n), (image, ego[3], clip_action(cfg.car, u_e), r, done)

    _, (imgs, speeds, labels, rs, dones) = jax.lax.scan(
        step, (jnp.asarray(cfg.ego_init, jnp.float32), jnp.asarray(False)), jnp.arange(cfg.horizon))
    return imgs, speeds, labels, rs, dones


def _bc_fit(net, theta, opt, state, data, key, epochs: int, batch: int = 64):
    """Adam on the MSE of normalised actions (a / 2, delta / 0.1) over `data` (imgs, v, labels)."""
    def predict(th, x, v):
        return jax.vmap(lambda im, sp: pol.highway_action(net, th, im, sp))(x, v)

    theta, state, per_epoch = fit_actions(predict, theta, opt, state, data, (2.0, 0.1),
                                          [jax.random.fold_in(key, e) for e in range(epochs)], batch)
    loss = np.nan
    for e, losses in enumerate(per_epoch):
        loss = float(np.mean(losses))
        print(f"  bc epoch {e} loss {loss:.4f}", flush=True)
    return theta, state, loss


AGGRESSIVE = dict(privileged=False, speeds=(10.0, 14.0, 18.0), margin=0.0)
CAUTIOUS = dict(privileged=False, speeds=(7.0, 10.0), margin=0.3)
STAGES = (  # (name, expert options, episodes, dagger rounds, dagger episodes, epochs, dagger epochs)
    ("privileged", dict(privileged=True), 64, 2, 32, 6, 3),
    ("aggressive", AGGRESSIVE, 64, 1, 32, 3, 2),
    ("cautious", CAUTIOUS, 48, 0, 0, 3, 0),
)


def _bc_stage(cfg, task, net, act, theta, key, expert: dict, episodes: int, dagger_rounds: int,
              dagger_episodes: int, epochs: int, dagger_epochs: int, chunk: int = 8):
    """One BC + DAgger stage (fresh Adam 1e-3): round 0 runs the expert (beta 1), round r mixes
    expert and policy per step with beta = 0.5^r; all visited states get expert labels."""
    collect = jax.jit(jax.vmap(lambda th, ph, k, b: collect_episode(cfg, act, th, ph, k, b, **expert),
                               (None, 0, 0, None)))
    opt = optax.adam(1e-3)
    state = opt.init(theta)
    k_data, k_fit = jax.random.split(key)
    data, log, loss, t0 = None, [], np.nan, time.time()
    for rnd in range(1 + dagger_rounds):
        beta = 0.5 ** rnd
        n_ep = episodes if rnd == 0 else dagger_episodes
        parts, costs = [], []
        for c in range(0, n_ep, chunk):
            kk = jax.random.fold_in(k_data, 1000 * rnd + c)
            phis = task.sample_phi(kk, chunk)
            imgs, speeds, labels, rs, dones = collect(theta, phis, jax.random.split(kk, chunk), beta)
            keep = ~np.asarray(dones).reshape(-1)
            parts.append((np.asarray(imgs).reshape((-1,) + imgs.shape[2:])[keep],
                          np.asarray(speeds).reshape(-1)[keep], np.asarray(labels).reshape(-1, 2)[keep]))
            costs.append(np.asarray(jax.nn.logsumexp(-cfg.softmin_sharpness * rs, axis=1)
                                    / cfg.softmin_sharpness))
        costs = np.concatenate(costs)
        new = tuple(np.concatenate([p[i] for p in parts]) for i in range(3))
        data = new if data is None else tuple(np.concatenate([a, b]) for a, b in zip(data, new))
        print(f"round {rnd} beta {beta} data {data[0].shape[0]} ({time.time() - t0:.0f} s)", flush=True)
        theta, state, loss = _bc_fit(net, theta, opt, state, tuple(map(jnp.asarray, data)),
                                     jax.random.fold_in(k_fit, rnd), epochs if rnd == 0 else dagger_epochs)
        log.append({"round": rnd, "beta": beta, "samples": int(data[0].shape[0]), "loss": loss,
                    "episode_failure_rate": float(np.mean(costs > cfg.failure_level)),
                    "episode_mean_cost": float(np.mean(costs))})
    return theta, {"samples": int(data[0].shape[0]), "final_loss": loss, "rounds": log,
                   "wall_s": time.time() - t0}


def pretrain_highway(key, quick: bool = False, stages=STAGES, theta_init=None, test_n: int = 200):
    """BC + DAgger stages from a sampling-MPC expert (5 lane x speed targets tracked for a 2 s
    look-ahead, scored with the task reward), each warm-starting from the last:
      1 privileged (the other cars' true future, 0.3 m margin, 7 / 10 / 13 m/s): cloned to
        0.5 % test failures (1 / 200, mean J 6.98): too safe to leave room for repair;
      2 aggressive (constant-velocity prediction of the other cars, no margin, 10 / 14 / 18
        m/s; the expert itself fails ~5-15 %): the clone drove faster, 0 / 200 failures (J 6.75);
      3 cautious (constant-velocity prediction, 0.3 m margin, 7 / 10 m/s): J sits close to J*
        (10 m/s gives ~7.2), so blocked or close passes fail.
    theta_init: start from this theta instead of a fresh init (all `stages` still run)."""
    from envs.highway.task import _config, make_policy
    from envs.render import RenderConfig
    import dataclasses
    overrides = {}
    if quick:
        overrides = dict(horizon=4, render=RenderConfig(width=32, height=32, march_steps=8,
                                                        shadow_steps=0, scene_top=3.0))
        stages = tuple((n, e, 2, 1, 2, 1, 1) for n, e, *_ in stages[-1:])
        test_n = 2
    cfg = dataclasses.replace(_config("highway"), **overrides)
    _, _, act = make_policy(cfg)
    net = pol.make_highway_network(cfg.render.height, cfg.render.width)
    k_init, k_stage, k_test = jax.random.split(key, 3)
    theta = net.init(k_init) if theta_init is None else jnp.asarray(theta_init, jnp.float32)
    task = make_highway_task("highway", theta0=theta, **overrides)
    info = {"method": "behaviour cloning + DAgger from sampling-MPC experts in stages (1 "
                      "privileged: true future of the other cars; 2 aggressive: constant-velocity "
                      "prediction, no margin, 10-18 m/s; 3 cautious: constant-velocity, 7-10 m/s), "
                      "phi from its prior; Adam 1e-3, MSE on (a / 2, delta / 0.1), minibatch 64",
            "expert": {"lanes_y_m": list(EXPERT_LANES), "lookahead_steps": EXPERT_HORIZON},
            "stages": [], "started_from": "random init" if theta_init is None else "theta_init"}
    t0 = time.time()
    for i, (name, expert, *sizes) in enumerate(stages):
        theta, st = _bc_stage(cfg, task, net, act, theta, jax.random.fold_in(k_stage, i), expert,
                              *sizes, chunk=2 if quick else 8)
        st.update(name=name, expert={k: (list(v) if isinstance(v, tuple) else v)
                                     for k, v in expert.items()},
                  episodes=sizes[0], dagger_rounds=sizes[1], dagger_episodes=sizes[2])
        info["stages"].append(st)
    info.update(samples=sum(s["samples"] for s in info["stages"]),
                final_loss=info["stages"][-1]["final_loss"], train_wall_s=time.time() - t0)
    info.update(evaluate(task, theta, k_test, test_n))
    return np.asarray(theta, np.float32), info
