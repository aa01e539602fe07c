"""AV intersection (the paper's Sec. VI-B) as an `envs.task.Task`: a camera-driven ego crosses past 3 cars.

Why: the paper's vision benchmark with the longest horizon. theta = the CNN driving policy's
weights (RGB-D 32x32 + speed -> [a, delta]); phi = the 3 crossing cars' waypoint offsets (m).
Closed loop per step: render from the ego -> policy -> bicycle step of the ego; the other cars
track their waypoints with LQR (envs.road); reward = collision term only (the eval reward).
J = -softmin(r, 0.5) + 0.1 elu(20 - x_final); J* = 11.0.
"""

from __future__ import annotations

import dataclasses
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from envs import priors, road
from envs.intersection import scene
from envs.policies import make_cnn_policy
from envs.render import RenderConfig, render_rgbd
from envs.render.objects import CAR_HEIGHT, CAR_LENGTH, CAR_WIDTH
from envs.task import Task, blocks_from_sizes, shared_policy_batch
from envs.vehicles import Bicycle, bicycle_step, dlqr, linearised
from envs.weights import resolve_theta0

Array = jax.Array
TASK_NAME = "intersection"
FAILURE_LEVEL = 11.0                                     # J*
EGO_INIT = (-20.0, -3.75, 0.0, 3.0)                      # [x, y, yaw, v], drives +x
OTHER_INIT = ((-3.75, 10.0, -0.5 * np.pi, 4.5),          # southbound
              (-3.75, 20.0, -0.5 * np.pi, 4.5),          # southbound
              (3.75, -30.0, 0.5 * np.pi, 4.5))           # northbound
OTHER_NAMES = ("southbound_0", "southbound_1", "northbound")
OTHER_COLORS = ((0.85, 0.15, 0.15), (0.15, 0.35, 0.9), (0.2, 0.75, 0.25))  # our choice (fixed)
N_WAYPOINTS = 5
LIGHT_DIR = (-0.2, -1.0, 1.5)     # the reference's mean light direction (its noise is scaled ~0)
SPEED_SCALE = 10.0                # the policy sees v / 10 m/s (our normalisation)
POLICY_SPEC = ((32, 32, 4), ((32, 6, 1), (32, 6, 1), (1, 6, 1)), 1, (32, 32), 2)
FAST_RENDER = RenderConfig(width=32, height=32, march_steps=48, shadow_steps=16, sharpness=100.0,
                           hard_min_march=True, max_dist=30.0, scene_top=3.05)


@dataclasses.dataclass(frozen=True)
class Crossing:
    """Static constants of the task; override fields for cheap tests."""
    horizon: int = 100
    collision_penalty: float = 10.0       # P_c of the eval reward
    collision_sharpness: float = 5.0      # sigmoid(-5 d)
    sdf_sharpness: float = 100.0          # smooth union of the collision SDF
    softmin_sharpness: float = 0.5
    progress_weight: float = 0.1          # 0.1 elu(20 - x_final)
    progress_target: float = 20.0
    finish_x: float = 15.0                # done when x > 15
    goal: tuple = (20.0, 0.0)             # done when |xy - goal| > 60
    goal_radius: float = 60.0
    lqr_speed: float = 4.5
    lqr_steer_gain: float = 2.0 * 0.1 / 1.0   # the reference's B[yaw, delta] entry
    noise_scale: float = 0.5              # prior covariance of each waypoint (tro5 repair runs)
    car: Bicycle = Bicycle(min_speed=0.1, max_speed=20.0)


def other_gains(c: Crossing) -> np.ndarray:
    """(3, 2, 4) LQR gains of the crossing cars: dlqr(Q = I, R = I) about v = 4.5 and heading
    -pi/2 (K_left) or +pi/2 (K_right), picked by the sign of each car's heading."""
    out = []
    for yaw in (s[2] for s in OTHER_INIT):
        a, b = linearised(c.car, float(np.sign(yaw)) * 0.5 * np.pi, c.lqr_speed)
        b[2, 1] = c.lqr_steer_gain
        out.append(dlqr(a, b, np.eye(4), np.eye(2)))
    return np.asarray(out, np.float32)


def nominal_phi() -> np.ndarray:
    """(30,) waypoints [0, -10] .. [0, -50] (southbound) and [0, 10] .. [0, 50] (northbound)."""
    steps = 10.0 * np.arange(1, N_WAYPOINTS + 1)
    rows = [np.stack([np.zeros(N_WAYPOINTS), np.sign(s[2]) * steps], -1) for s in OTHER_INIT]
    return np.asarray(rows, np.float32).reshape(-1)


def other_trajectories(c: Crossing, phi: Array) -> Array:
    """(T + 1, 3, 4) states of the crossing cars (they ignore the ego): LQR waypoint tracking."""
    init = jnp.asarray(OTHER_INIT, phi.dtype)
    wps = phi.reshape(len(OTHER_INIT), N_WAYPOINTS, 2)
    return road.track_waypoints_rollout(c.car, jnp.asarray(other_gains(c)), init, wps, c.horizon)


def crossing_scene(others: Array):
    """Scene of the walls and the 3 crossing cars (others (3, 4)); the ego is not drawn."""
    colors = jnp.asarray(OTHER_COLORS, others.dtype)
    return road.road_scene(scene.walls(others.dtype), others[:, :3], colors,
                           ground=road.ground_plane(dtype=others.dtype))


def observe(ego: Array, others: Array, cfg: RenderConfig) -> Array:
    """(H, W, 4) policy image from the ego's camera: [depth / max_dist, r, g, b]."""
    cam = road.mounted_camera(ego[:3], scene.CAMERA_FORWARD, scene.CAMERA_HEIGHT, scene.CAMERA_FOV)
    img = render_rgbd(crossing_scene(others), cam, jnp.asarray(LIGHT_DIR, ego.dtype), cfg)
    return jnp.concatenate([img.depth[..., None] / cfg.max_dist, img.rgb], axis=-1)


def ego_distance(c: Crossing, ego: Array, others: Array) -> Array:
    """d_min (m): smooth SDF of walls + crossing cars at the ego's 4 corners, 0.75 car height."""
    objs = crossing_scene(others).objects
    return road.collision_distance(objs, ego[:3], CAR_LENGTH, CAR_WIDTH, 0.75 * CAR_HEIGHT,
                                   c.sdf_sharpness)


def rollout(c: Crossing, cfg: RenderConfig, controller: Callable, phi: Array, record: bool = False,
            labeler: Callable | None = None) -> dict:
    """Closed loop of T steps. controller(image (H, W, 4), ego (4,), k) -> u (2,) drives the ego;
    labeler(ego, k) -> (2,) (optional) is recorded beside it (DAgger labels). Per step: observe,
    act, step every car, reward at the new state; after done the state freezes, reward 0."""
    traj = other_trajectories(c, phi)
    goal = jnp.asarray(c.goal, phi.dtype)

    def step(carry, k):
        ego, others, done = carry
        image = observe(ego, others, cfg)
        u = controller(image, ego, k)
        ego_n, others_n = bicycle_step(c.car, ego, u), traj[k + 1]
        d = ego_distance(c, ego_n, others_n)
        reward = jnp.where(done, 0.0, road.collision_reward(d, c.collision_penalty,
                                                            c.collision_sharpness))
        far = jnp.sum((ego_n[:2] - goal) ** 2) > c.goal_radius ** 2
        done_n = done | (d < 0.0) | (ego_n[0] > c.finish_x) | far
        ego_n, others_n = road.freeze(done, (ego, others), (ego_n, others_n))
        out = {"reward": reward, "ego": ego_n, "others": others_n, "done": done_n,
               "d_min": d, "action": u, "active": ~done}
        if record:
            out["image"] = image
        if labeler is not None:
            out["label"] = labeler(ego, k)
        return (ego_n, others_n, done_n), out

    init = (jnp.asarray(EGO_INIT, phi.dtype), traj[0], jnp.asarray(False))
    _, out = jax.lax.scan(step, init, jnp.arange(c.horizon))
    return out


def episode_cost(c: Crossing, rewards: Array, x_final: Array) -> Array:
    """J = -softmin(r, 0.5) + 0.1 elu(20 - x_final)."""
    return (road.softmin_cost(rewards, c.softmin_sharpness)
            + c.progress_weight * jax.nn.elu(c.progress_target - x_final))


def policy_controller(net, theta: Array) -> Callable:
    """The CNN policy as a controller: u = net(theta, image, v / SPEED_SCALE) (the bicycle clips)."""
    return lambda image, ego, k: net.apply(theta, image, ego[3] / SPEED_SCALE)


def make_intersection_task(name: str = TASK_NAME, *, render: RenderConfig | None = None,
                           theta0="pretrained", **overrides) -> Task:
    """The intersection Task; `overrides` replace Crossing fields (horizon, noise_scale, ...);
    theta0: "pretrained" (envs/weights/intersection.npz, required) or an explicit (53123,) array."""
    c = Crossing(**overrides)
    cfg = FAST_RENDER if render is None else render
    net = make_cnn_policy(*POLICY_SPEC)
    theta0_arr, theta0_info = resolve_theta0(TASK_NAME, theta0, net.size)
    theta0_j = jnp.asarray(theta0_arr)
    nominal = jnp.asarray(nominal_phi())
    phi_std = float(np.sqrt(c.noise_scale))

    def cost_and_out(theta, phi):
        out = rollout(c, cfg, policy_controller(net, theta), phi)
        return episode_cost(c, out["reward"], out["ego"][-1, 0]), out

    def simulate(theta, phi):
        out = rollout(c, cfg, policy_controller(net, theta), phi, record=True)
        image = out.pop("image")
        out["camera_depth"] = image[..., 0] * cfg.max_dist
        out["camera_rgb"] = image[..., 1:]
        out["cost"] = episode_cost(c, out["reward"], out["ego"][-1, 0])
        out["time"] = c.car.dt * jnp.arange(1, c.horizon + 1, dtype=phi.dtype)
        return out

    def phi_logprior(phi):  # mean over the 15 waypoints of the 2-D Gaussian log-density
        return priors.gaussian_logpdf(phi, nominal, phi_std) / (phi.shape[-1] // 2)

    theta_blocks = blocks_from_sizes([(n, s, "", f"policy weight {n}")
                                      for n, s in zip(net.layout.names, net.layout.sizes)])
    phi_blocks = blocks_from_sizes([(n, 2 * N_WAYPOINTS, "m", f"{n} car: waypoint offsets "
                                     "[dx0, dy0, ..., dx4, dy4] from its start, world frame")
                                    for n in OTHER_NAMES])

    def cost(theta, phi):
        return cost_and_out(theta, phi)[0]

    return Task(
        name=name, theta_dim=net.size, phi_dim=nominal.shape[0], failure_level=FAILURE_LEVEL,
        theta_blocks=theta_blocks, phi_blocks=phi_blocks,
        init_theta=lambda key, n: jnp.tile(theta0_j[None], (n, 1)), theta_center=theta0_j,
        sample_phi=lambda key, n: priors.gaussian_sample(key, n, nominal, phi_std, nominal.shape[0]),
        theta_logprior=lambda theta: priors.block_mean_gaussian_logpdf(theta, theta0_j, net.layout,
                                                                       1.0),
        phi_logprior=phi_logprior, cost=cost, simulate=simulate,
        # the test-set batches share one policy's weights: 0.87x the flat batch; the samplers' grids
        # were slower per policy (1.17x, 1.50x) and keep the flat batch
        # (benchmarks/results/cost_grid_intersection.json)
        policy_batch=shared_policy_batch(cost),
        description=("AV intersection: a CNN policy (RGB-D 32x32 + speed -> [a, delta]) drives "
                     "the ego across an uncontrolled crossing past 3 cars whose LQR-tracked "
                     "waypoints are phi; J > 11 on a collision in the crossing or no progress."),
        metadata={
            "units": "m, s, rad", "dt_s": c.car.dt, "horizon": c.horizon,
            "duration_s": c.horizon * c.car.dt, "failure_level": FAILURE_LEVEL,
            "image": {"height": cfg.height, "width": cfg.width, "channels":
                      ["depth / max_dist", "r", "g", "b"], "max_dist_m": cfg.max_dist,
                      "miss_depth": cfg.miss_depth, "fov_y_deg": 90.0,
                      "camera": f"{scene.CAMERA_FORWARD} m ahead of the ego centre, "
                                f"{scene.CAMERA_HEIGHT} m up, along the heading",
                      "march_steps": cfg.march_steps, "shadow_steps": cfg.shadow_steps,
                      "hard_min_march": cfg.hard_min_march, "sharpness": cfg.sharpness},
            "policy": {**net.info, "parameters": net.size, "inputs": "image (32, 32, 4), speed "
                       f"v / {SPEED_SCALE} m/s", "outputs": "[a m/s^2, delta rad], clipped by the "
                       "bicycle to |a| <= 2, |delta| <= 0.1",
                       "note": "the reference's 63,525 DPs add a critic MLP (290->32->32->1) and "
                               "log_action_std that the cost never uses (they get only prior and "
                               "noise); theta here is the 53,123-weight actor path"},
            "theta0": theta0_info.get("method", theta0_info.get("source", "")),
            "phi": "3 cars x 5 waypoints x (dx, dy) offsets (m) from each car's start; the car "
                   "tracks start + interp(waypoints, k / (T - 1)) with LQR",
            "phi_nominal": nominal_phi().tolist(), "phi_prior": f"N(nominal, {c.noise_scale} I) "
                   "per waypoint, log-prior = mean over waypoints (tro5 repair runs' noise 0.5)",
            "ego_init": list(EGO_INIT), "others_init": [list(s) for s in OTHER_INIT],
            "bicycle": dataclasses.asdict(c.car), "lqr": {"speed": c.lqr_speed,
                       "B_yaw_delta": c.lqr_steer_gain, "Q": "I", "R": "I"},
            "cost": "J = 2 logsumexp(-0.5 r) + 0.1 elu(20 - x_final); r = -10 sigmoid(-5 d_min) "
                    "(eval reward: collision only); d_min = smooth SDF (k 100) of walls + cars "
                    "at the ego's 4 corners at 0.75 x 2.15 m; done: d_min < 0, x > 15 or "
                    "|xy - (20, 0)| > 60, then state frozen and r = 0",
            "walls": "8 rounded boxes 15 x 1 x 3 (rounding 0.3), inner faces |x|, |y| = 7.5, "
                     "to +-22.5, standing on the ground (centre z 1.5: our choice)",
        },
    )
