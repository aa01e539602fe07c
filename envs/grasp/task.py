"""Grasp tasks (the paper's Sec. VI-B) as `envs.task.Task`s: a U-Net predicts the grasp affordance of a mug or
a box from one depth image; J = mean over pixels of (true - predicted affordance)^2, J* = 0.003.

Why: the paper's 4-d failure space (object x, y, rotation, distractor y) against a 266,247-weight
policy. One render per (theta, phi): no dynamics, so every "time" axis in simulate has length 1.
J is differentiable w.r.t. theta (the network) and phi (the renderer's implicit hit-point
gradients reach both the depth input and the true affordance; no silhouette gradients).
Each task loads its own theta0 file (envs/weights/<task>.npz), trained on its own object.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from envs import priors
from envs.grasp import scene as gs
from envs.policies import make_unet
from envs.render import RenderConfig
from envs.task import Task, blocks_from_sizes, shared_policy_batch
from envs.weights import resolve_theta0

KINDS = {"grasp_box": "box", "grasp_mug": "mug"}
FAILURE_LEVEL = 0.003
PHI_MEAN = (0.0, 0.0, float(np.pi / 2), -0.5)
PHI_STD = (0.1, 0.1, float(np.pi / 4), 0.5)
PHI_BLOCKS = (("object_x", 1, "m", "object centre x ~ N(0, 0.1^2)"),
              ("object_y", 1, "m", "object centre y ~ N(0, 0.1^2)"),
              ("rotation", 1, "rad", "object yaw about +z ~ N(pi/2, (pi/4)^2)"),
              ("distractor_y", 1, "m", "distractor box y (x = -0.6) ~ N(-0.5, 0.5^2)"))


def policy_network():
    """The affordance U-Net: (64, 64, 1) depth / 2 m in, sigmoid mask (64, 64) + fingers (6,)."""
    return make_unet((64, 64, 1))


def predict(net, theta, depth):
    """(mask (H, W), fingers (6,)) of the network on a depth image (H, W) in m."""
    return net.apply(theta, (depth / gs.DEPTH_MAX)[..., None])


def affordance_mse(truth, mask):
    """J: the mean over pixels of (true - predicted affordance)^2; (..., H, W) -> (...)."""
    return jnp.mean((truth - mask) ** 2, axis=(-2, -1))


def make_grasp_task(name: str, render: RenderConfig | None = None, theta0="pretrained") -> Task:
    """The task `name` in KINDS. render: a RenderConfig (64 x 64: the U-Net's input size; fewer
    march steps for cheap tests); theta0: "pretrained" (envs/weights/<name>.npz) or an array."""
    if name not in KINDS:
        raise ValueError(f"unknown grasp task {name!r}; known: {', '.join(KINDS)}")
    kind = KINDS[name]
    cfg = gs.render_config(kind) if render is None else render
    if (cfg.width, cfg.height) != (64, 64):
        raise ValueError(f"{name}: the U-Net takes 64 x 64 images, render is "
                         f"{cfg.width} x {cfg.height}")
    net = policy_network()
    layout = net.layout
    theta0_np = resolve_theta0(name, theta0, layout.size)[0]
    theta0_j = jnp.asarray(theta0_np)
    mean, std = jnp.asarray(PHI_MEAN, jnp.float32), jnp.asarray(PHI_STD, jnp.float32)

    def rollout(theta, phi):
        obs = gs.observe(kind, phi, cfg)
        mask, head = predict(net, theta, obs.depth)
        return obs, mask, head, affordance_mse(obs.affordance, mask)

    def cost(theta, phi):
        return rollout(theta, phi)[3]

    def cost_grid(thetas, phis):
        """J (a, b) of every policy thetas (a, dt) on every scene phis (b, dp): each scene
        rendered once, then the U-Net one policy at a time on the b images (weights shared).

        Why: the render does not depend on theta, but envs.task.per_policy_cost_grid renders every
        scene once per policy inside its loop; its reverse pass then also runs once per policy.
        One core, an actor's grids (benchmarks/results/grasp_grid.json): the failure grid's
        value_and_grad 0.76-0.85x, the repair grid's 0.91-1.01x; equal to float32 round-off."""
        obs = jax.vmap(lambda phi: gs.observe(kind, phi, cfg))(phis)

        def one_policy(theta):
            masks = jax.vmap(lambda depth: predict(net, theta, depth)[0])(obs.depth)
            return affordance_mse(obs.affordance, masks)

        return jax.lax.map(one_policy, thetas)

    def simulate(theta, phi):
        """One observation (time axis of length 1): depth, true / predicted affordance, fingers."""
        obs, mask, head, j = rollout(theta, phi)
        return {
            "time": jnp.zeros((1,), jnp.float32),
            "camera_depth": obs.depth[None],              # (1, H, W) m, 0 = beyond 2 m
            "affordance_true": obs.affordance[None],      # (1, H, W) in [0, 1]
            "affordance_pred": mask[None],                # (1, H, W) in (0, 1)
            "fingers_pred": head[None],                   # (1, 6) m, two 3-D finger positions
            "fingers_true": gs.fingers(kind, phi)[None],  # (1, 6) m
            "reward": -j[None],                           # (1,) = -J
            "cost": j,
        }

    theta_blocks = blocks_from_sizes(
        [(n, size, "", f"U-Net weights {n} {shape}") for (n, shape), size
         in zip(layout.entries, layout.sizes)])
    return Task(
        name=name, theta_dim=layout.size, phi_dim=4, failure_level=FAILURE_LEVEL,
        theta_blocks=theta_blocks, phi_blocks=blocks_from_sizes(list(PHI_BLOCKS)),
        init_theta=lambda key, n: jnp.tile(theta0_j[None], (n, 1)), theta_center=theta0_j,
        sample_phi=lambda key, n: priors.gaussian_sample(key, n, mean, std, 4),
        theta_logprior=lambda theta: priors.block_mean_gaussian_logpdf(theta, theta0_j, layout,
                                                                       1.0),
        phi_logprior=lambda phi: priors.gaussian_logpdf(phi, mean, std),
        cost=cost, simulate=simulate, cost_grid=cost_grid,
        policy_batch=shared_policy_batch(cost),
        description=(f"Grasp ({kind}): a U-Net predicts the grasp affordance from a 64 x 64 depth "
                     "image of the object beside a distractor box; J = per-pixel mean squared "
                     "error against the rendered ground truth, failure when J > 0.003."),
        metadata={
            "object": kind, "units": "m, rad", "horizon": 1, "dt_s": None,
            "image": {"width": cfg.width, "height": cfg.height, "channels": 1,
                      "input": "depth / 2.0 m (0 where nothing is hit within 2 m)"},
            "camera": {"position": list(gs.CAMERA_POSITION), "target": list(gs.CAMERA_TARGET),
                       "fov_deg": 90.0},
            "render": {"march_steps": cfg.march_steps, "march_compact_after": cfg.march_compact_after,
                       "march_chunk": cfg.march_chunk,
                       "march_restages": [list(st) for st in cfg.march_restages],
                       "march_min_step": cfg.march_min_step, "hard_min_march": cfg.hard_min_march,
                       "max_dist": cfg.max_dist,
                       "sharpness": cfg.sharpness, "scene_top": cfg.scene_top,
                       "depth_max": gs.DEPTH_MAX},
            "network": dict(net.info, parameters=layout.size),
            "failure_level": FAILURE_LEVEL, "cost": "mean over pixels of (true - pred)^2",
            "affordance": "exp(-10 * distance to the grasp set) on the object, 0 elsewhere; "
                          "grasp set: mug = handle, box = centre lines of the broad faces",
            "phi": [b[0] for b in PHI_BLOCKS], "phi_mean": list(PHI_MEAN),
            "phi_std": list(PHI_STD),
            "theta0": "pretrained" if isinstance(theta0, str) else "given",
            "theta0_file": f"envs/weights/{name}.npz",
        },
    )
