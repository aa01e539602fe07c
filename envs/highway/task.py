"""AV highway tasks (the paper's Sec. VI-B and VII-A): the ego overtakes two LQR-driven cars seen through its camera.

Why: RADIUM's vision benchmark; theta = the driving policy (CNN on 32x32 RGB-D for `highway`,
a plan + depth MLP for the 1/10-scale `highway_car`), phi = the other cars' waypoints (m,
relative to each car's fixed initial state). The closed loop renders, acts, steps the bicycle,
scores 0.1 dx/dt - P_c sigmoid(-k d_min) and freezes after a collision or the finish line.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from envs import road
from envs.priors import block_mean_gaussian_logpdf
from envs.render import RenderConfig, render_depth, render_rgbd
from envs.task import Task, blocks_from_sizes, shared_policy_batch
from envs.vehicles import Bicycle, lqr_gain
from envs.weights import resolve_theta0
from envs.highway import policy as pol

Array = jax.Array


@dataclasses.dataclass(frozen=True)
class HighwayConfig:
    """Static facts of one highway variant (lengths m, speeds m/s, angles rad, time s)."""
    name: str
    car: Bicycle
    ego_init: tuple
    others_init: tuple                 # ((x, y, yaw, v), ...)
    nominal_waypoints: tuple           # ((dx, dy), ...) per car, relative to its initial state
    prior_std: float                   # per-coordinate std (sqrt of the prior's variance)
    lqr_speed: float
    horizon: int
    penalty: float                     # P_c
    collision_sharpness: float         # k in sigmoid(-k d)
    softmin_sharpness: float
    failure_level: float
    x_done: float
    wall_y: tuple
    wall_half: tuple
    wall_rounding: float
    car_scale: float                   # envs.render.objects.car scale
    collision_z: float                 # height of the ego's 4 corner points
    camera_forward: float              # mount: ahead of the car centre, height, pitch down
    camera_height: float
    camera_pitch: float
    camera_hfov: float                 # horizontal field of view
    rgb: bool
    render: RenderConfig
    light_dir: tuple = (-0.2, -1.0, 1.5)
    sdf_sharpness: float = 100.0
    speed_reward: float = 0.1
    other_colors: tuple = ((0.2, 0.4, 0.9), (0.2, 0.75, 0.3))

    @property
    def car_length(self) -> float:
        return 4.3 * self.car_scale

    @property
    def car_width(self) -> float:
        return 2.8 * self.car_scale

    @property
    def fov_y(self) -> float:
        r = self.render
        return float(2.0 * np.arctan(np.tan(0.5 * self.camera_hfov) * r.height / r.width))


def _config(name: str) -> HighwayConfig:
    wp5 = tuple((10.0 * (i + 1), 0.0) for i in range(5))
    if name == "highway":
        return HighwayConfig(
            name=name, car=Bicycle(), ego_init=(-100.0, -3.0, 0.0, 10.0),
            others_init=((-90.0, -3.0, 0.0, 7.0), (-70.0, 3.0, 0.0, 8.0)),
            nominal_waypoints=(wp5, wp5), prior_std=1.0, lqr_speed=8.5, horizon=60,
            penalty=10.0, collision_sharpness=5.0, softmin_sharpness=0.5, failure_level=7.5,
            x_done=90.0, wall_y=(-8.0, 8.0), wall_half=(100.0, 0.5, 1.5), wall_rounding=0.3,
            car_scale=1.0, collision_z=0.5 * 2.15, camera_forward=2.2, camera_height=1.2,
            camera_pitch=0.05, camera_hfov=0.5 * np.pi, rgb=True,
            render=RenderConfig(width=32, height=32, march_steps=48, shadow_steps=16,
                                sharpness=100.0, hard_min_march=True, max_dist=30.0,
                                scene_top=3.0))
    if name == "highway_car":
        wp6 = tuple((float(i), 0.0) for i in range(6))
        return HighwayConfig(
            name=name, car=pol.CAR_BICYCLE, ego_init=pol.EGO_INIT,
            others_init=((-3.5, -0.5, 0.0, 0.5), (-1.5, 0.5, 0.0, 0.5)),
            nominal_waypoints=(wp6, wp6), prior_std=float(np.sqrt(0.05)), lqr_speed=0.5,
            horizon=60, penalty=5.0, collision_sharpness=20.0, softmin_sharpness=10.0,
            failure_level=2.2, x_done=5.0, wall_y=(-1.1, 1.1), wall_half=(5.0, 0.35, 0.15),
            wall_rounding=0.0, car_scale=0.1, collision_z=0.5 * 0.215, camera_forward=0.1,
            camera_height=0.15, camera_pitch=0.0, camera_hfov=0.5 * np.pi, rgb=False,
            render=RenderConfig(width=16, height=12, march_steps=48, shadow_steps=0,
                                sharpness=1000.0, hard_min_march=True, max_dist=5.0,
                                scene_top=0.3, hit_tol=2e-3, t_min=1e-3))
    raise ValueError(f"unknown highway task {name!r}; known: highway, highway_car")


def make_highway_task(name: str, render: RenderConfig | None = None, horizon: int | None = None,
                      theta0: Any = "pretrained", **overrides) -> Task:
    """`highway` or `highway_car`; overrides replace HighwayConfig fields (tests: small render /
    horizon); theta0 = "pretrained" loads envs/weights/<name>.npz, an array is used as is."""
    cfg = _config(name)
    if render is not None:
        overrides["render"] = render
    if horizon is not None:
        overrides["horizon"] = horizon
    cfg = dataclasses.replace(cfg, **overrides)
    return build_task(cfg, theta0)


def others_trajectory(cfg: HighwayConfig, phi: Array) -> Array:
    """(T + 1, n, 4) states of the other cars tracking their waypoints phi (n * p * 2,)."""
    init = jnp.asarray(cfg.others_init, jnp.float32)
    n, p = init.shape[0], len(cfg.nominal_waypoints[0])
    gain = jnp.asarray(lqr_gain(cfg.car, 0.0, cfg.lqr_speed), jnp.float32)
    return road.track_waypoints_rollout(cfg.car, gain, init, phi.reshape(n, p, 2), cfg.horizon)


def static_objects(cfg: HighwayConfig) -> tuple:
    return road.walls(cfg.wall_y, cfg.wall_half, cfg.wall_rounding)


def observe(cfg: HighwayConfig, ego: Array, others: Array):
    """(depth (H, W) m, rgb (H, W, 3) or None) from the ego's camera; others (n, 4)."""
    colors = jnp.asarray(cfg.other_colors, jnp.float32)
    scene = road.road_scene(static_objects(cfg), others[:, :3], colors, cfg.car_scale,
                            road.ground_plane(checker=2.5 * cfg.car_scale))
    cam = road.mounted_camera(ego[:3], cfg.camera_forward, cfg.camera_height, cfg.fov_y,
                              cfg.camera_pitch)
    if cfg.rgb:
        img = render_rgbd(scene, cam, jnp.asarray(cfg.light_dir, jnp.float32), cfg.render)
        return img.depth, img.rgb
    return render_depth(scene, cam, cfg.render), None


def collision(cfg: HighwayConfig, ego: Array, others: Array) -> Array:
    """d_min (m) of the ego's corners to the walls and the other cars."""
    objs = static_objects(cfg) + tuple(road.car(others[i, :3], scale=cfg.car_scale)
                                       for i in range(others.shape[0]))
    return road.collision_distance(objs, ego[:3], cfg.car_length, cfg.car_width,
                                   cfg.collision_z, cfg.sdf_sharpness)


def make_policy(cfg: HighwayConfig):
    """(network info, size, act(theta, depth, rgb, ego, t) -> u (2,))."""
    if cfg.name.startswith("highway_car"):
        layout = pol.car_policy_layout()

        def act(theta, depth, rgb, ego, t):
            return pol.car_policy_action(theta, depth, ego, t)
        return layout["layout"], {"kind": "SimpleDepthPolicy", "mlp_params": layout["mlp_params"],
                                  "plan_params": 12, "mlp_sizes": [192, 32, 32, 32, 2]}, act
    net = pol.make_highway_network(cfg.render.height, cfg.render.width)

    def act(theta, depth, rgb, ego, t):
        image = jnp.concatenate([(depth / cfg.render.max_dist)[..., None], rgb], axis=-1)
        return pol.highway_action(net, theta, image, ego[3])
    return net.layout, dict(net.info), act


def rollout(cfg: HighwayConfig, act, theta: Array, phi: Array, record: bool = False):
    """Closed loop over T steps; returns rewards (T,) and, if record, per-step arrays."""
    others_all = others_trajectory(cfg, phi)
    ego0 = jnp.asarray(cfg.ego_init, jnp.float32)
    ts = jnp.linspace(0.0, 1.0, cfg.horizon, dtype=jnp.float32)

    def step(carry, k):
        ego, others, done = carry
        depth, rgb = observe(cfg, ego, others)
        u = act(theta, depth, rgb, ego, ts[k])
        ego_n = road.step_car(cfg.car, ego, u)
        others_n = others_all[k + 1]
        d = collision(cfg, ego_n, others_n)
        r = (cfg.speed_reward * (ego_n[0] - ego[0]) / cfg.car.dt
             + road.collision_reward(d, cfg.penalty, cfg.collision_sharpness))
        r = jnp.where(done, 0.0, r)
        ego_n, others_n = road.freeze(done, (ego, others), (ego_n, others_n))
        done_n = done | (d < 0.0) | (ego_n[0] > cfg.x_done)
        out = {"reward": r, "d_min": d, "done": done_n}
        if record:
            out.update(ego=ego_n, others=others_n, action=u, camera_depth=depth)
            if rgb is not None:
                out["camera_rgb"] = rgb
        return (ego_n, others_n, done_n), out

    init = (ego0, others_all[0], jnp.asarray(False))
    _, out = jax.lax.scan(step, init, jnp.arange(cfg.horizon))
    return out


def build_task(cfg: HighwayConfig, theta0: Any = "pretrained") -> Task:
    layout, net_info, act = make_policy(cfg)
    theta0_arr, weights_info = resolve_theta0(cfg.name, theta0, layout.size)
    theta0_j = jnp.asarray(theta0_arr)
    n_cars, n_pts = len(cfg.others_init), len(cfg.nominal_waypoints[0])
    nominal = jnp.asarray(cfg.nominal_waypoints, jnp.float32).reshape(-1)
    phi_dim = nominal.shape[0]

    def sample_phi(key, n):
        return nominal + cfg.prior_std * jax.random.normal(key, (n, phi_dim), jnp.float32)

    def phi_logprior(phi):
        # the reference's mean (not sum) over waypoints of the per-waypoint 2-D Gaussian
        z = ((phi - nominal) / cfg.prior_std).reshape(n_cars * n_pts, 2)
        per_wp = jnp.sum(-0.5 * z * z - jnp.log(cfg.prior_std) - 0.5 * jnp.log(2 * jnp.pi), -1)
        return jnp.mean(per_wp)

    def cost(theta, phi):
        out = rollout(cfg, act, theta, phi)
        return road.softmin_cost(out["reward"], cfg.softmin_sharpness)

    def simulate(theta, phi):
        out = rollout(cfg, act, theta, phi, record=True)
        out["time"] = cfg.car.dt * (1.0 + jnp.arange(cfg.horizon, dtype=jnp.float32))
        out["cost"] = road.softmin_cost(out["reward"], cfg.softmin_sharpness)
        out["collided"] = jnp.any(out["d_min"] < 0.0)
        return out

    theta_blocks = blocks_from_sizes(
        [(n, s, "", f"policy weights {n} {list(sh)}") for (n, sh), s in
         zip(layout.entries, layout.sizes)])
    phi_blocks = blocks_from_sizes(
        [(f"car_{i}", n_pts * 2, "m", f"other car {i}: {n_pts} waypoints (dx, dy) relative to "
          f"its initial state {list(cfg.others_init[i])}") for i in range(n_cars)])
    r = cfg.render
    metadata = {
        "units": "m, s, rad, m/s", "horizon": cfg.horizon, "dt_s": cfg.car.dt,
        "axle_length_m": cfg.car.axle_length, "max_steer_rad": cfg.car.max_steer,
        "max_accel_mps2": cfg.car.max_accel, "speed_range_mps": [cfg.car.min_speed, cfg.car.max_speed],
        "ego_init": list(cfg.ego_init), "others_init": [list(s) for s in cfg.others_init],
        "phi": "other cars' waypoints (car, point, xy), m, added to each car's initial xy; "
               "linear interpolation over t = linspace(0, 1, T); LQR (Q = I, R = I) at "
               f"v = {cfg.lqr_speed} m/s tracks [x0 + dx(t), y0 + dy(t), yaw0, v0]",
        "phi_prior": f"N(nominal, {cfg.prior_std ** 2:g} I) per waypoint; log-prior = mean over "
                     "waypoints of the 2-D log-density (reference)",
        "nominal_waypoints": [list(map(list, w)) for w in cfg.nominal_waypoints],
        "reward": f"{cfg.speed_reward} dx/dt - {cfg.penalty} sigmoid(-{cfg.collision_sharpness} "
                  f"d_min); d_min = min over the ego's 4 corners (z = {cfg.collision_z:.4g} m) "
                  f"of the smooth-union SDF (sharpness {cfg.sdf_sharpness}) of walls + other cars",
        "done": f"d_min < 0 or x > {cfg.x_done} m: state frozen, reward 0 afterwards",
        "cost": f"J = -softmin(rewards, {cfg.softmin_sharpness})", "failure_level": cfg.failure_level,
        "walls": {"y": list(cfg.wall_y), "half_size": list(cfg.wall_half),
                  "rounding": cfg.wall_rounding},
        "car_scale": cfg.car_scale, "car_length_m": cfg.car_length, "car_width_m": cfg.car_width,
        "camera": {"mount_forward_m": cfg.camera_forward, "height_m": cfg.camera_height,
                   "pitch_down_rad": cfg.camera_pitch, "hfov_rad": cfg.camera_hfov,
                   "vfov_rad": cfg.fov_y, "image_hw": [r.height, r.width],
                   "channels": "depth, r, g, b" if cfg.rgb else "depth",
                   "depth_normalisation": (f"depth / {r.max_dist} (max_dist), misses 0"
                                           if cfg.rgb else "metres, misses -> 1.0 m (policy)"),
                   "ego_car_drawn": False},
        "render": dataclasses.asdict(r), "light_dir": list(cfg.light_dir),
        "network": net_info, "theta_dim": layout.size, "theta0": weights_info.get("method", "?"),
        "theta_prior": "block-mean Gaussian around theta0, scale 1.0 (the research code's; "
                       "theta_prior.kind=gaussian replaces it)",
    }
    if cfg.name == "highway":
        metadata["network_note"] = ("actor only (53,123): the reference's 63,525 include a critic "
                                    "and log_action_std that get only prior and noise; no critic here")
    else:
        metadata["car_policy"] = {k: v for k, v in pol.car_policy_layout().items() if k != "layout"}

    return Task(
        name=cfg.name, theta_dim=layout.size, phi_dim=phi_dim, failure_level=cfg.failure_level,
        theta_blocks=theta_blocks, phi_blocks=phi_blocks,
        init_theta=lambda key, n: jnp.tile(theta0_j[None], (n, 1)), theta_center=theta0_j,
        sample_phi=sample_phi,
        theta_logprior=lambda th: block_mean_gaussian_logpdf(th, theta0_j, layout, 1.0),
        phi_logprior=phi_logprior, cost=cost, simulate=simulate,
        # the CNN's test-set batches share one policy's weights; the car's depth MLP gains nothing
        policy_batch=shared_policy_batch(cost) if net_info.get("kind") == "cnn" else None,
        description=(f"AV {cfg.name}: the ego car overtakes two LQR-driven cars seen through its "
                     "camera; phi = their waypoints; J > J* on a collision or slow driving."),
        metadata=metadata)
