"""Drone landing tasks `drone_static` / `drone_dynamic` (the paper's Sec. VI-B) as `envs.task.Task`s.

Why: the paper's vision-in-the-loop drone benchmark. A CNN policy sees 32x32 RGB-D from a camera
on the drone (looking along its yaw) plus [x, y, z, cos yaw, sin yaw] and outputs
(v, yaw_rate) = 2 tanh(raw); it must reach the pad at the origin through trees in wind.
phi (dim 12 in both tasks, as the paper's table; the research scripts' 26 also randomise the start
state and give every tree a velocity):
  * drone_static: 5 trees' xy (10) + wind (2); the start state is fixed at [-10, 0, 1, 0].
  * drone_dynamic: 3 trees' xy (6) + velocities of the first 2 trees (4) + wind (2): fewer trees
    so that tree motion fits the paper's 12 dims; trees 0 and 1 move by vel dt every substep.
Priors: tree xy smoothed uniform on [-8, -1] x [-4, 4] (b = 50), velocities N(0, 0.25^2),
wind N(0, 0.1^2). Dynamics: dt 0.1 s, 2 substeps per policy step (the research repair setting),
so T = 70 steps = 14 s. Reward -10 sigmoid(-5 d_min); done (state frozen) on d_min < 0.05,
|p - [0, 0, 1]| < 0.25, |p - goal| > 15 or x > 0.5. J = -softmin(r, 1) + 0.5 |xy_T|, J* = 6.5.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from envs import priors
from envs.drone.scene import SCENE_TOP, collision_distance, drone_scene
from envs.policies import make_cnn_policy
from envs.render import RenderConfig, look_at, render_rgbd
from envs.smooth import softmin
from envs.task import Task, blocks_from_sizes, per_policy_cost_grid, shared_policy_batch
from envs.weights import resolve_theta0

TASKS = {"drone_static": (5, 0), "drone_dynamic": (3, 2)}  # name: (trees, moving trees)
# 8 shadow steps, not 16: over open ground a shadow ray's step (its distance to the scene) grows
# with its height, so it leaves the 2.05 m scene slab in about 6. Side by side, 8 steps took
# 0.95x (drone_static) and 0.94x (drone_dynamic) of J's forward time with 16, and moved the RGB
# by at most 0.20 along one trajectory (benchmarks/results/drone_parts.json).
FAST_RENDER = RenderConfig(width=32, height=32, march_steps=48, shadow_steps=8, sharpness=100.0,
                           max_dist=50.0, scene_top=SCENE_TOP, hard_min_march=True,
                           hard_min_shadow=True)
START = (-10.0, 0.0, 1.0, 0.0)         # [x, y, z, yaw] (m, rad)
GOAL = (0.0, 0.0, 1.0)
TREE_LO, TREE_HI, TREE_B = (-8.0, -4.0), (-1.0, 4.0), 50.0
VEL_STD, WIND_STD = 0.25, 0.1
LIGHT = (-1.0, -1.0, 5.0)
P_C, FAILURE_LEVEL = 10.0, 6.5


@dataclasses.dataclass(frozen=True)
class DroneConfig:
    """Static facts of one drone task (hashable)."""
    name: str
    n_trees: int
    n_moving: int
    horizon: int = 70            # policy steps
    dt: float = 0.1              # s per substep
    substeps: int = 2            # dynamics substeps per policy step (same action)
    render: RenderConfig = FAST_RENDER

    @property
    def phi_dim(self) -> int:
        return 2 * self.n_trees + 2 * self.n_moving + 2


class Carry(NamedTuple):
    """state (4,) [x, y, z, yaw]; trees (n, 2) current tree xy; done () bool (frozen once set)."""
    state: jax.Array
    trees: jax.Array
    done: jax.Array


def split_phi(cfg: DroneConfig, phi):
    """phi (dim,) -> tree_xy (n, 2), tree_vel (n, 2) (zero for static trees), wind (2,)."""
    n, m = cfg.n_trees, cfg.n_moving
    xy = phi[:2 * n].reshape(n, 2)
    vel = jnp.zeros((n, 2), phi.dtype).at[:m].set(phi[2 * n:2 * n + 2 * m].reshape(m, 2))
    return xy, vel, phi[2 * n + 2 * m:2 * n + 2 * m + 2]


def observe(cfg: DroneConfig, state, trees, wind):
    """-> image (H, W, 4) = [depth / max_dist, r, g, b], extra (5,), the RGBD rendered."""
    scene = drone_scene(trees, wind)
    pos = state[:3]
    heading = jnp.stack([jnp.cos(state[3]), jnp.sin(state[3]), jnp.zeros_like(state[3])])
    cam = look_at(pos, pos + heading, fov_y=jnp.pi / 2)
    img = render_rgbd(scene, cam, jnp.asarray(LIGHT, jnp.float32), cfg.render)
    image = jnp.concatenate([img.depth[..., None] / cfg.render.max_dist, img.rgb], axis=-1)
    extra = jnp.stack([state[0], state[1], state[2], jnp.cos(state[3]), jnp.sin(state[3])])
    return image, extra, img


def terminal(cfg: DroneConfig, state, d_min):
    goal = jnp.asarray(GOAL, state.dtype)
    dist = jnp.sqrt(jnp.sum((state[:3] - goal) ** 2) + 1e-12)
    return (d_min < 0.05) | (dist < 0.25) | (dist > 15.0) | (state[0] > 0.5)


def advance(cfg: DroneConfig, carry: Carry, action, tree_vel, wind):
    """Apply action (2,) = (v m/s, yaw rate rad/s) for `substeps` substeps; freeze once done.
    -> (new carry, d_min at the new state)."""
    state, trees, done = carry
    d_min = jnp.zeros((), state.dtype)
    for _ in range(cfg.substeps):
        x, y, z, yaw = state
        moved = jnp.stack([x + (action[0] * jnp.cos(yaw) + wind[0]) * cfg.dt,
                           y + (action[0] * jnp.sin(yaw) + wind[1]) * cfg.dt,
                           z, yaw + action[1] * cfg.dt])
        new_trees = trees + tree_vel * cfg.dt
        state = jnp.where(done, state, moved)
        trees = jnp.where(done, trees, new_trees)
        d_min = collision_distance(drone_scene(trees, wind), state[:3], cfg.render.sharpness)
        done = done | terminal(cfg, state, d_min)
    return Carry(state, trees, done), d_min


def rollout(cfg: DroneConfig, act: Callable, phi, start=None):
    """Closed loop for cfg.horizon steps. act(t, image, extra, carry) -> (action (2,), aux).
    -> dict of (T, ...) arrays: states (after each step), trees, reward, d_min, done, action,
    camera images (what the policy saw at each step) and aux."""
    tree_xy, tree_vel, wind = split_phi(cfg, phi)
    state0 = jnp.asarray(START if start is None else start, phi.dtype)
    carry0 = Carry(state0, tree_xy, jnp.zeros((), bool))

    def step(carry, t):
        image, extra, img = observe(cfg, carry.state, carry.trees, wind)
        action, aux = act(t, image, extra, carry)
        new, d_min = advance(cfg, carry, action, tree_vel, wind)
        reward = -P_C * jax.nn.sigmoid(-5.0 * d_min)
        out = {"state": new.state, "trees": new.trees, "reward": reward, "d_min": d_min,
               "done": new.done, "action": action, "camera_depth": img.depth,
               "camera_rgb": img.rgb, "aux": aux}
        return new, out

    _, traj = jax.lax.scan(step, carry0, jnp.arange(cfg.horizon))
    return traj


def landing_cost(reward, final_state):
    """J = -softmin(rewards, 1) + 0.5 sqrt(|xy_T|^2 + 1e-3)."""
    xy = final_state[:2]
    return -softmin(reward, 1.0) + 0.5 * jnp.sqrt(jnp.sum(xy * xy) + 1e-3)


def drone_network():
    """The research code's DroneLandingPolicy: 83,619 parameters."""
    return make_cnn_policy((32, 32, 4), [(32, 7, 1), (32, 7, 1), (1, 7, 1)], 5, [64] * 4, 2)


def policy_action(net, theta, image, extra):
    """(v, yaw_rate) = 2 tanh(network output)."""
    return 2.0 * jnp.tanh(net.apply(theta, image, extra))


def sample_phi(cfg: DroneConfig, key, n: int):
    k1, k2, k3 = jax.random.split(key, 3)
    xy = priors.uniform_sample(k1, n * cfg.n_trees, TREE_LO, TREE_HI).reshape(n, -1)
    vel = VEL_STD * jax.random.normal(k2, (n, 2 * cfg.n_moving), jnp.float32)
    wind = WIND_STD * jax.random.normal(k3, (n, 2), jnp.float32)
    return jnp.concatenate([xy, vel, wind], axis=1)


def phi_logprior(cfg: DroneConfig, phi):
    n, m = cfg.n_trees, cfg.n_moving
    xy = phi[:2 * n].reshape(n, 2)
    lp = priors.smoothed_uniform_logpdf(xy, jnp.asarray(TREE_LO), jnp.asarray(TREE_HI), TREE_B)
    lp = lp + priors.gaussian_logpdf(phi[2 * n:2 * n + 2 * m], 0.0, VEL_STD)
    return lp + priors.gaussian_logpdf(phi[2 * n + 2 * m:], 0.0, WIND_STD)


def make_drone_task(name: str, theta0: Any = "pretrained", **overrides) -> Task:
    """`name` in TASKS; overrides replace DroneConfig fields (render, horizon, substeps, n_trees,
    n_moving, dt); theta0: "pretrained" (envs/weights/<name>.npz, an error if missing) or an
    array."""
    if name not in TASKS:
        raise ValueError(f"unknown drone task {name!r}; known: {', '.join(TASKS)}")
    n_trees, n_moving = TASKS[name]
    cfg = DroneConfig(name, **{"n_trees": n_trees, "n_moving": n_moving, **overrides})
    if not 0 <= cfg.n_moving <= cfg.n_trees:
        raise ValueError(f"n_moving={cfg.n_moving} must be in [0, n_trees={cfg.n_trees}]")
    net = drone_network()
    theta0_np, theta0_info = resolve_theta0(name, theta0, net.size)
    theta0_j = jnp.asarray(theta0_np)

    def simulate(theta, phi):
        traj = rollout(cfg, lambda t, im, ex, c: (policy_action(net, theta, im, ex), ()), phi)
        traj.pop("aux")
        traj["time"] = (jnp.arange(cfg.horizon) + 1) * cfg.dt * cfg.substeps
        traj["cost"] = landing_cost(traj["reward"], traj["state"][-1])
        traj["collided"] = jnp.any(traj["d_min"] < 0.05)
        return traj

    def cost(theta, phi):
        traj = rollout(cfg, lambda t, im, ex, c: (policy_action(net, theta, im, ex), ()), phi)
        return landing_cost(traj["reward"], traj["state"][-1])

    theta_blocks = blocks_from_sizes([(n_, s, "", f"network weights {n_}")
                                      for n_, s in zip(net.layout.names, net.layout.sizes)])
    phi_spec = [(f"tree_{i}_xy", 2, "m", f"tree {i} initial centre (x, y)")
                for i in range(cfg.n_trees)]
    phi_spec += [(f"tree_{i}_vel", 2, "m/s", f"tree {i} velocity (vx, vy)")
                 for i in range(cfg.n_moving)]
    phi_spec += [("wind", 2, "m/s", "wind velocity (wx, wy) added to the drone's velocity")]
    r = cfg.render
    return Task(
        name=name, theta_dim=net.size, phi_dim=cfg.phi_dim, failure_level=FAILURE_LEVEL,
        theta_blocks=theta_blocks, phi_blocks=blocks_from_sizes(phi_spec),
        init_theta=lambda key, n: jnp.tile(theta0_j[None], (n, 1)), theta_center=theta0_j,
        sample_phi=lambda key, n: sample_phi(cfg, key, n),
        theta_logprior=lambda th: priors.block_mean_gaussian_logpdf(th, theta0_j, net.layout, 1.0),
        phi_logprior=lambda ph: phi_logprior(cfg, ph),
        cost=cost, simulate=simulate,
        # one CNN's weights shared by its batch: 0.59-0.68x the flat batch
        # (benchmarks/results/cost_grid_drone_static.json)
        cost_grid=per_policy_cost_grid(cost), policy_batch=shared_policy_batch(cost),
        description=(f"Drone landing ({'moving' if cfg.n_moving else 'static'} trees): a CNN "
                     "policy on 32x32 RGB-D flies through trees in wind to the pad at the origin; "
                     "J > 6.5 on a collision or landing far from the pad."),
        metadata={
            "units": "m, s, rad", "horizon": cfg.horizon, "dt_s": cfg.dt,
            "substeps": cfg.substeps, "policy_step_s": cfg.dt * cfg.substeps,
            "start_state": list(START), "goal": list(GOAL), "failure_level": FAILURE_LEVEL,
            "n_trees": cfg.n_trees, "n_moving_trees": cfg.n_moving,
            "phi": ("tree xy (n_trees x 2, m), velocities of the first n_moving trees "
                    "(n_moving x 2, m/s), wind (2, m/s); dim 12 as in the paper "
                    "(research scripts: 26 with start state and all tree velocities)"),
            "phi_prior": {"tree_xy": f"smoothed uniform on {TREE_LO}-{TREE_HI}, b={TREE_B}",
                          "tree_vel": f"N(0, {VEL_STD}^2)", "wind": f"N(0, {WIND_STD}^2)"},
            "image": [r.height, r.width, 4],
            "image_channels": "depth / max_dist (0 = no hit), r, g, b in [0, 1]",
            "max_dist_m": r.max_dist, "march_steps": r.march_steps,
            "shadow_steps": r.shadow_steps, "render_sharpness": r.sharpness,
            "hard_min_march": r.hard_min_march, "hard_min_shadow": r.hard_min_shadow,
            "light_dir": list(LIGHT), "fov_deg": 90.0,
            "policy_extra_inputs": ["x", "y", "z", "cos yaw", "sin yaw"],
            "action": "(v m/s, yaw rate rad/s) = 2 tanh(network output)",
            "network": net.info, "theta_dim": net.size, "theta0": theta0_info,
            "reward": "-10 sigmoid(-5 d_min), d_min = SDF(objects and ground) - 0.05",
            "cost": "-softmin(reward, 1) + 0.5 sqrt(|xy_T|^2 + 1e-3)",
        },
    )
