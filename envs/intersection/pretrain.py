"""theta0 of the intersection task: behaviour cloning + DAgger from a privileged sampling-MPC expert.

Why: the paper's initial policy is BC from a sampling MPC that knows the crossing cars (paper Sec. VI-B).
Our expert knows their exact future (they ignore the ego), scores 125 three-phase acceleration
plans over 4 s (progress + collision penalty on rectangle gaps) and keeps the lane with a P-law.
"""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import numpy as np
import optax

from envs.intersection import task as itask
from envs.policies.behaviour_cloning import fit_actions
from envs.policies.calibration import bisect_to_target_rate
from envs.render import RenderConfig
from envs.render.objects import CAR_LENGTH, CAR_WIDTH
from envs.vehicles import bicycle_step

Array = jax.Array
PLAN_HORIZON = 40                    # steps (4 s)
PHASES = (0, 10, 25, PLAN_HORIZON)   # a plan holds one acceleration per phase
ACCELS = (-2.0, -1.0, 0.0, 1.0, 2.0)
SAFETY_MARGIN = 1.0                  # m, rectangle gap the expert keeps
MAX_PLAN_SPEED = 9.0                 # m/s, the expert's speed cap
LANE_Y = -3.75
ACTION_SCALE = np.asarray([2.0, 0.1], np.float32)   # |a| and |delta| limits: loss normalisation
# The BC + DAgger policy fails (almost) no prior draw, which leaves nothing to repair: theta0 is
# that policy with its acceleration output bias shifted (a more aggressive driver) by the amount
# that fails TARGET_FAILURE_RATE of CALIBRATION_DRAWS prior draws, searched per run by bisection
# over ACCEL_BIAS_SHIFT_RANGE (low, start, high; m/s^2). A fixed +0.6, picked on one host's BC
# policy, failed 0.5 % there and 60.5 % on another host's: the failure rate is steep in the shift.
TARGET_FAILURE_RATE = 0.10
CALIBRATION_TOLERANCE = 0.03
CALIBRATION_DRAWS = 100
CALIBRATION_EVALUATIONS = 8
ACCEL_BIAS_SHIFT_RANGE = (-1.0, 0.0, 2.0)
EVALUATION_CHUNK = 50   # episodes per compiled call (calibration and test share the one shape)


def plans() -> np.ndarray:
    """(125, PLAN_HORIZON) acceleration sequences: every 3-phase combination of ACCELS."""
    grid = np.stack(np.meshgrid(ACCELS, ACCELS, ACCELS, indexing="ij"), -1).reshape(-1, 3)
    lengths = np.diff(PHASES)
    return np.repeat(grid, lengths, axis=1).astype(np.float32)


def lane_steer(ego: Array) -> Array:
    """delta keeping the ego on y = -3.75 heading +x (P-law on lateral and heading error)."""
    return -0.03 * (ego[..., 1] - LANE_Y) - 0.4 * ego[..., 2]


def rectangle_gap(ego: Array, other: Array) -> Array:
    """Separating-axis gap (m, < 0 when overlapping) of two 4.3 x 2.8 car rectangles at poses
    ego (..., 3+) and other (..., 3+); a lower bound of their distance when apart."""
    axes = []
    for yaw in (ego[..., 2], other[..., 2]):
        axes += [jnp.stack([jnp.cos(yaw), jnp.sin(yaw)], -1),
                 jnp.stack([-jnp.sin(yaw), jnp.cos(yaw)], -1)]
    half = (0.5 * CAR_LENGTH, 0.5 * CAR_WIDTH)
    delta = other[..., :2] - ego[..., :2]
    gaps = []
    for n in axes:
        r = sum(h * jnp.abs(jnp.sum(a * n, -1)) for h, a in zip(half, axes[:2]))
        r = r + sum(h * jnp.abs(jnp.sum(a * n, -1)) for h, a in zip(half, axes[2:]))
        gaps.append(jnp.abs(jnp.sum(delta * n, -1)) - r)
    return jnp.max(jnp.stack(gaps), axis=0)


def extended_trajectories(c: itask.Crossing, phi: Array) -> Array:
    """(T + 1 + PLAN_HORIZON, 3, 4): the crossing cars' exact states, then constant velocity."""
    traj = itask.other_trajectories(c, phi)
    last = traj[-1]
    j = jnp.arange(1, PLAN_HORIZON + 1, dtype=phi.dtype)[:, None]
    vel = jnp.stack([last[:, 3] * jnp.cos(last[:, 2]), last[:, 3] * jnp.sin(last[:, 2])], -1)
    xy = last[None, :, :2] + c.car.dt * j[..., None] * vel[None]
    tail = jnp.concatenate([xy, jnp.broadcast_to(last[None, :, 2:], xy.shape[:2] + (2,))], -1)
    return jnp.concatenate([traj, tail], axis=0)


def expert_action(c: itask.Crossing, traj_ext: Array, candidates: Array, ego: Array, k) -> Array:
    """(2,) [a, delta]: first action of the best plan (progress - 1000 sum sigmoid(-10 (gap -
    margin)) - speed-cap penalty), the crossing cars' states known exactly."""
    future = jax.lax.dynamic_slice_in_dim(traj_ext, k + 1, PLAN_HORIZON, axis=0)  # (H, 3, 4)

    def step(s, inputs):
        a, others = inputs
        u = jnp.stack([a, jnp.broadcast_to(lane_steer(s), a.shape)], -1)
        s = bicycle_step(c.car, s, u)
        gap = jnp.min(rectangle_gap(s[:, None, :], others[None]), axis=1)   # (P,)
        return s, (gap, s[:, 3])

    s0 = jnp.broadcast_to(ego, (candidates.shape[0], 4))
    s_end, (gaps, speeds) = jax.lax.scan(step, s0, (candidates.T, future))
    collide = jnp.sum(jax.nn.sigmoid(-10.0 * (gaps - SAFETY_MARGIN)), axis=0)
    fast = jnp.sum(jax.nn.relu(speeds - MAX_PLAN_SPEED) ** 2, axis=0)
    score = 1000.0 * collide + 10.0 * fast - s_end[:, 0]
    return jnp.stack([candidates[jnp.argmin(score), 0], lane_steer(ego)])


def _episodes(c, cfg, net, candidates, theta, phis: Array, key, noise: Array, mix: Array):
    """Vmapped episodes: images (E, T, H, W, 4), speeds (E, T), expert labels (E, T, 2), active
    mask (E, T) and cost J (E,). The ego runs mix * policy + (1 - mix) * expert plus noise (one
    compiled function for expert data (mix 0), DAgger and the test evaluation (mix 1, noise 0))."""
    def one(phi, k_noise):
        ext = extended_trajectories(c, phi)
        eps = noise * jax.random.normal(k_noise, (c.horizon, 2))
        expert = lambda ego, k: expert_action(c, ext, candidates, ego, k)  # noqa: E731

        def ctrl(img, ego, k):
            u_pi = net.apply(theta, img, ego[3] / itask.SPEED_SCALE)
            return mix * u_pi + (1.0 - mix) * expert(ego, k) + eps[k]

        out = itask.rollout(c, cfg, ctrl, phi, record=True, labeler=expert)
        speed = jnp.concatenate([jnp.asarray(itask.EGO_INIT[3:], phi.dtype), out["ego"][:-1, 3]])
        cost = itask.episode_cost(c, out["reward"], out["ego"][-1, 0])
        return out["image"], speed, out["label"], out["active"], cost
    keys = jax.random.split(key, phis.shape[0])
    return jax.vmap(one)(phis, keys)


def _train(net, theta, data, key, epochs: int, batch: int, lr: float):
    """Adam on the normalised MSE between net(image, v / 10) and the expert labels (active steps)."""
    opt = optax.adam(lr)
    epoch_keys = []
    for _ in range(epochs):
        key, k = jax.random.split(key)
        epoch_keys.append(k)

    def predict(th, img, v):
        return jax.vmap(net.apply, in_axes=(None, 0, 0))(th, img, v / itask.SPEED_SCALE)

    theta, _, per_epoch = fit_actions(predict, theta, opt, opt.init(theta), data, ACTION_SCALE,
                                      epoch_keys, batch)
    losses = [loss for epoch in per_epoch for loss in epoch]
    return theta, float(np.mean(losses[-max(1, len(losses) // 10):])), len(losses)


def pretrain(task_name: str, key, quick: bool = False) -> tuple[np.ndarray, dict]:
    """(theta0 (53123,), info): BC on expert episodes, then DAgger rounds on the policy's own
    episodes (expert labels), domain-randomised over the phi prior; then the acceleration bias
    shift bisected on calibration draws (TARGET_FAILURE_RATE); then the test failure rate."""
    if task_name != itask.TASK_NAME:
        raise ValueError(f"intersection pretrain builds only {itask.TASK_NAME!r}, not {task_name!r}")
    t_start = time.time()
    if quick:
        c, cfg = itask.Crossing(horizon=6), RenderConfig(width=32, height=32, march_steps=4,
                                                         shadow_steps=0, max_dist=30.0)
        episodes, dagger, epochs, n_test, batch = (2,), 0, 1, 2, 4
        n_cal, cal_evals = 2, 2
    else:
        c, cfg = itask.Crossing(), itask.FAST_RENDER
        episodes, dagger, epochs, n_test, batch = (48, 32, 32), 2, 6, 200, 64
        n_cal, cal_evals = CALIBRATION_DRAWS, CALIBRATION_EVALUATIONS
    net = itask.make_cnn_policy(*itask.POLICY_SPEC)
    key, k_init = jax.random.split(key)
    theta = net.init(k_init)
    candidates = jnp.asarray(plans())
    nominal = jnp.asarray(itask.nominal_phi())
    std = float(np.sqrt(c.noise_scale))
    noise = jnp.asarray([0.3, 0.01])  # executed-action noise (state diversity); labels are clean
    run = jax.jit(lambda th, ph, k, nz, mix: _episodes(c, cfg, net, candidates, th, ph, k, nz, mix))
    pool, info_rounds = [], []
    for r in range(1 + dagger):
        key, k_phi, k_run, k_fit = jax.random.split(key, 4)
        n_ep = episodes[min(r, len(episodes) - 1)]
        phis = nominal + std * jax.random.normal(k_phi, (n_ep, nominal.shape[0]))
        imgs, speeds, labels, active, costs = run(theta, phis, k_run, noise, jnp.float32(r > 0))
        mask = np.asarray(active).reshape(-1)
        pool.append(tuple(np.asarray(a).reshape((-1,) + a.shape[2:])[mask]
                          for a in (imgs, speeds, labels)))
        data = tuple(np.concatenate([p[i] for p in pool]) for i in range(3))
        theta, loss, steps = _train(net, theta, data, k_fit, epochs, batch, 1e-3)
        info_rounds.append({"round": r, "episodes": n_ep, "policy_driven": r > 0,
                            "driver_failure_rate": float(np.mean(np.asarray(costs) > itask.FAILURE_LEVEL)),
                            "frames": int(mask.sum()), "train_frames": int(data[0].shape[0]),
                            "gd_steps": steps, "final_loss": loss, "wall_s": time.time() - t_start})
    bias = dict(zip(net.layout.names, net.layout.offsets))["dense2/b"]  # first entry: a's bias
    zero = jnp.zeros(2)

    def policy_costs(th, phis_np: np.ndarray, k) -> np.ndarray:
        """(N,) J of the policy alone (mix 1, no noise): the same closed loop and J as task.cost."""
        chunks = np.array_split(phis_np, max(1, len(phis_np) // EVALUATION_CHUNK))
        return np.concatenate([np.asarray(run(th, p, k, zero, jnp.float32(1.0))[4]) for p in chunks])

    bc_theta = theta

    def shifted(shift: float) -> Array:
        """The BC + DAgger policy with its acceleration output bias raised by `shift` m/s^2."""
        return bc_theta.at[bias].add(jnp.float32(shift))

    # calibration draws (their own key; not the test draws below) choose the bias shift
    key, k_cal = jax.random.split(key)
    cal_phis = np.asarray(nominal + std * jax.random.normal(k_cal, (n_cal, nominal.shape[0])))
    low, start, high = ACCEL_BIAS_SHIFT_RANGE
    cal = bisect_to_target_rate(
        lambda shift: float(np.mean(policy_costs(shifted(shift), cal_phis, k_cal) > itask.FAILURE_LEVEL)),
        TARGET_FAILURE_RATE, start=start, low=low, high=high, tolerance=CALIBRATION_TOLERANCE,
        max_evaluations=cal_evals)
    theta = shifted(cal.value)
    key, k_test = jax.random.split(key)
    phis = nominal + std * jax.random.normal(k_test, (n_test, nominal.shape[0]))
    costs = policy_costs(theta, np.asarray(phis), k_test)
    failure_level = itask.FAILURE_LEVEL
    info = {
        "method": "behaviour cloning + DAgger from a privileged sampling-MPC expert (exact future "
                  "of the crossing cars; 125 three-phase acceleration plans over 4 s; lane P-law), "
                  f"domain randomised over the phi prior N(nominal, {c.noise_scale} I); then the "
                  f"acceleration output bias shifted by {cal.value:+.4f} m/s^2, the value that "
                  f"bisection found to fail {cal.failure_rate:.1%} of {n_cal} calibration draws "
                  f"(target {TARGET_FAILURE_RATE:.0%} +- {CALIBRATION_TOLERANCE:.0%})",
        "accel_bias_shift": cal.value,
        "calibration": {"target_failure_rate": TARGET_FAILURE_RATE,
                        "tolerance": CALIBRATION_TOLERANCE, "draws": int(n_cal),
                        "failure_rate": cal.failure_rate,
                        "within_tolerance": cal.within_tolerance,
                        "shift_range": list(ACCEL_BIAS_SHIFT_RANGE),
                        "trace": [[v, r] for v, r in cal.trace]},
        "optimizer": "adam lr 1e-3, batch %d, normalised MSE (a / 2, delta / 0.1)" % batch,
        "expert_action_noise_std": [0.3, 0.01], "rounds": info_rounds,
        "episodes": int(sum(r["episodes"] for r in info_rounds)),
        "frames": int(info_rounds[-1]["train_frames"]),
        "gd_steps": int(sum(r["gd_steps"] for r in info_rounds)),
        "final_loss": info_rounds[-1]["final_loss"],
        "test_n": int(n_test), "test_failure_rate": float(np.mean(costs > failure_level)),
        "test_mean_cost": float(np.mean(costs)), "test_max_cost": float(np.max(costs)),
        "failure_level": failure_level, "quick": quick, "layout_size": int(net.size),
        "wall_s": time.time() - t_start,
    }
    return np.asarray(theta, np.float32), info
