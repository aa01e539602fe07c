"""The drone-landing world as a renderer Scene: ground, landing pad with a red H, wind sock,
green trees and three walls, plus the collision distance the reward uses.

Why: one home for the geometry shared by rendering, the reward and the pretraining expert.
"""

from __future__ import annotations

import jax.numpy as jnp

from envs.render import Box, Cylinder, Plane, Scene, scene_distance
from envs.smooth import softmin

TREE_RADIUS = 0.5           # m (cylinders of radius 0.5 m, 2 m tall)
TREE_HEIGHT = 2.0
WALL_Y = 4.0                # side walls' centre lines y = +-4, 30 x 0.5 x 1 m
WALL_SIZE = (30.0, 0.5, 1.0)
BACK_WALL_X = -15.0         # back wall's centre line (0.5 x 8.5 x 1 m, closes the corridor)
SOCK_POSITION = (0.6, 0.6, 0.1)
COLLISION_MARGIN = 0.05     # d_min = scene SDF at the drone - 0.05
SCENE_TOP = 2.05            # nothing lies above this height (trees are 2 m tall)
TREE_COLOR = (0.1, 0.55, 0.15)
WALL_COLOR = (0.65, 0.6, 0.55)
PAD_COLOR = (0.12, 0.12, 0.14)
H_COLOR = (0.9, 0.08, 0.08)
SOCK_COLOR = (1.0, 0.5, 0.0)
GROUND_COLOR = (0.45, 0.5, 0.35)


def _box(center, size, color, rounding=0.0, rot=None) -> Box:
    return Box(jnp.asarray(center, jnp.float32), 0.5 * jnp.asarray(size, jnp.float32),
               jnp.asarray(rounding, jnp.float32), jnp.asarray(color, jnp.float32), rot)


def _sock_rotation(wind):
    """(3, 3) yaw rotation pointing the sock's long axis down-wind; finite at zero wind."""
    w = wind + jnp.asarray([1e-3, 0.0], wind.dtype)
    n = jnp.sqrt(jnp.sum(w * w) + 1e-12)
    c, s = w[0] / n, w[1] / n
    z, o = jnp.zeros_like(c), jnp.ones_like(c)
    return jnp.stack([jnp.stack([c, -s, z]), jnp.stack([s, c, z]), jnp.stack([z, z, o])])


def static_objects() -> tuple:
    """Pad (1 x 1 x 0.01 dark box), the H (three thin red boxes on it) and the three walls."""
    h = 0.02
    return (
        _box((0.0, 0.0, 0.005), (1.0, 1.0, 0.01), PAD_COLOR),
        _box((0.0, 0.25, 0.01), (0.6, 0.1, h), H_COLOR),
        _box((0.0, -0.25, 0.01), (0.6, 0.1, h), H_COLOR),
        _box((0.0, 0.0, 0.01), (0.1, 0.4, h), H_COLOR),
        _box((0.0, WALL_Y, 0.5), WALL_SIZE, WALL_COLOR, 0.05),
        _box((0.0, -WALL_Y, 0.5), WALL_SIZE, WALL_COLOR, 0.05),
        _box((BACK_WALL_X, 0.0, 0.5), (WALL_SIZE[1], 2 * WALL_Y + 0.5, 1.0), WALL_COLOR, 0.05),
    )


def drone_scene(tree_xy, wind) -> Scene:
    """tree_xy (n, 2) m, wind (2,) m/s -> Scene (trees: capped cylinders standing on the ground)."""
    half = jnp.float32(0.5 * TREE_HEIGHT)
    trees = tuple(Cylinder(jnp.stack([tree_xy[i, 0], tree_xy[i, 1], half]),
                           jnp.float32(TREE_RADIUS), half, jnp.asarray(TREE_COLOR, jnp.float32))
                  for i in range(tree_xy.shape[0]))
    sock = _box(SOCK_POSITION, (0.3, 0.06, 0.06), SOCK_COLOR, 0.0, _sock_rotation(wind))
    ground = Plane(jnp.zeros(3, jnp.float32), jnp.asarray([0.0, 0.0, 1.0], jnp.float32),
                   jnp.asarray(GROUND_COLOR, jnp.float32), checker=2.0)
    return Scene(objects=static_objects() + (sock,) + trees, ground=ground)


def collision_distance(scene: Scene, position, sharpness: float):
    """d_min = smooth union of the objects' and the ground's SDF at position (3,), minus 0.05."""
    p = (position[0], position[1], position[2])
    d_obj = scene_distance(scene.objects, p, sharpness)
    d_ground = position[2] - scene.ground.point[2]
    return softmin(jnp.stack([d_obj, d_ground]), sharpness) - COLLISION_MARGIN
