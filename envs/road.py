"""Road pieces shared by the AV tasks (highway, highway_car, intersection): scenes, other cars,
collision distance, rewards and the done rule (the paper's Sec. VI-B and VII-A). API (all pure, batched where said):
  waypoint_reference(init (n,4), waypoints (n,p,2), t) -> (n,4)   init with xy += interp(t)
  track_waypoints_rollout(car, gains (2,4)|(n,2,4), init (n,4), waypoints (n,p,2), horizon)
      -> (horizon + 1, n, 4) LQR-tracked states s_0 = init .. s_T, reference at t = k / (T - 1)
  walls(y_centres, half_size (3,), rounding, color) -> tuple[Box];  road_scene(static, poses
      (n,3), colors (n,3), scale, ground) -> Scene of walls/static objects + envs.render car()s
  ego_corners(pose (3,), length, width, z) -> Vec3 of (4,);  collision_distance(objects, pose,
      length, width, z, sharpness=100) -> () min over corners of the smooth scene SDF (no ground)
  collision_reward(d, penalty, sharpness=5) = -penalty sigmoid(-sharpness d)
  softmin_cost(rewards (T,), s) = (1/s) logsumexp(-s r) = -softmin(r, s);  freeze(done, old, new)
  mounted_camera(pose (3,), forward, height, fov_y, pitch=0) -> Camera on a car, looking ahead
"""

from __future__ import annotations

from typing import Sequence

import jax
import jax.numpy as jnp

from envs.render import Box, Camera, Plane, Scene, car, look_at
from envs.render.sdf import Vec3, scene_distance
from envs.vehicles import Bicycle, bicycle_step, linear_interpolate, track_reference

Array = jax.Array
GREY = (0.6, 0.6, 0.62)
ASPHALT = (0.35, 0.35, 0.38)


def waypoint_reference(init: Array, waypoints: Array, t: Array) -> Array:
    """Reference states (n, 4): each car's initial state with xy shifted by its waypoint polyline
    (n, p, 2, world-frame offsets, not rotated by the heading) at progress t in [0, 1]."""
    offsets = jax.vmap(linear_interpolate, in_axes=(0, None))(waypoints, t)
    return init.at[:, :2].add(offsets)


def track_waypoints_rollout(car_model: Bicycle, gains: Array, init: Array, waypoints: Array,
                            horizon: int) -> Array:
    """(horizon + 1, n, 4) states of n cars tracking their waypoint references with LQR gains
    (2, 4) shared or (n, 2, 4) per car; step k tracks the reference at t_k = linspace(0, 1, T)[k]."""
    n = init.shape[0]
    gains = jnp.broadcast_to(jnp.asarray(gains, init.dtype), (n, 2, 4))
    ts = jnp.linspace(0.0, 1.0, horizon, dtype=init.dtype)

    def step(s, t):
        ref = waypoint_reference(init, waypoints, t)
        u = jax.vmap(track_reference)(gains, s, ref)
        s_next = bicycle_step(car_model, s, u)
        return s_next, s_next

    _, states = jax.lax.scan(step, init, ts)
    return jnp.concatenate([init[None], states], axis=0)


def walls(y_centres: Sequence[float], half_size, rounding: float, color=GREY,
          x_centre: float = 0.0, dtype=jnp.float32) -> tuple:
    """Axis-aligned rounded wall boxes centred at (x_centre, y, 0), one per y."""
    f = lambda v: jnp.asarray(v, dtype)  # noqa: E731
    return tuple(Box(f([x_centre, y, 0.0]), f(half_size), f(rounding), f(color))
                 for y in y_centres)


def ground_plane(color=ASPHALT, checker: float | None = 2.5, dtype=jnp.float32) -> Plane:
    """The road surface z = 0 (analytic in the renderer, excluded from collisions)."""
    f = lambda v: jnp.asarray(v, dtype)  # noqa: E731
    return Plane(f([0.0, 0.0, 0.0]), f([0.0, 0.0, 1.0]), f(color), checker=checker)


def road_scene(static: tuple, poses: Array, colors: Array, scale: float = 1.0,
               ground: Plane | None = None) -> Scene:
    """Scene of `static` objects (walls, blocks) plus one envs.render car per row of poses
    (n, 3) = (x, y, yaw) with body colours (n, 3); pass the cars to draw (the ego is usually not)."""
    cars = tuple(car(poses[i], colors[i], scale=scale) for i in range(poses.shape[0]))
    return Scene(objects=tuple(static) + cars, ground=ground)


def ego_corners(pose: Array, length: float, width: float, z: float) -> Vec3:
    """The 4 corners (front-left, front-right, rear-left, rear-right) of a car footprint at height z."""
    sx = jnp.asarray([1.0, 1.0, -1.0, -1.0], pose.dtype) * (0.5 * length)
    sy = jnp.asarray([1.0, -1.0, 1.0, -1.0], pose.dtype) * (0.5 * width)
    c, s = jnp.cos(pose[2]), jnp.sin(pose[2])
    return (pose[0] + c * sx - s * sy, pose[1] + s * sx + c * sy, jnp.full((4,), z, pose.dtype))


def collision_distance(objects: tuple, pose: Array, length: float, width: float, z: float,
                       sharpness: float = 100.0) -> Array:
    """min over the ego's 4 corners of the smooth-union SDF of `objects` (walls + other cars,
    never the ego or the ground), metres; < 0 means a corner is inside something."""
    d = scene_distance(objects, ego_corners(pose, length, width, z), sharpness)
    return jnp.min(d)


def collision_reward(d: Array, penalty: float, sharpness: float = 5.0) -> Array:
    """-P_c sigmoid(-sharpness d): about -P_c / 2 at contact, ~0 a few 1/sharpness away."""
    return -penalty * jax.nn.sigmoid(-sharpness * d)


def softmin_cost(rewards: Array, sharpness: float) -> Array:
    """J = -softmin(rewards, s) = (1/s) logsumexp(-s r) over all entries (a soft worst reward)."""
    return jax.nn.logsumexp(-sharpness * rewards) / sharpness


def freeze(done: Array, old, new):
    """`old` where done (the state stops after a terminal step), else `new`; pytrees alike."""
    return jax.tree_util.tree_map(lambda o, n: jnp.where(done, o, n), old, new)


def mounted_camera(pose: Array, forward: float, height: float, fov_y: float,
                   pitch: float = 0.0) -> Camera:
    """Camera at `forward` m ahead of the car's reference point along its heading, `height` m up,
    looking along the heading, tilted down by `pitch` rad; fov_y vertical field of view (rad)."""
    c, s = jnp.cos(pose[2]), jnp.sin(pose[2])
    z = jnp.asarray(height, pose.dtype)
    pos = jnp.stack([pose[0] + forward * c, pose[1] + forward * s, z])
    look = jnp.stack([c * jnp.cos(pitch), s * jnp.cos(pitch), -jnp.sin(jnp.asarray(pitch, pose.dtype))])
    return look_at(pos, pos + look, (0.0, 0.0, 1.0), fov_y)


def step_car(car_model: Bicycle, s: Array, u: Array) -> Array:
    """The ego's bicycle step (re-exported so tasks import one module)."""
    return bicycle_step(car_model, s, u)
