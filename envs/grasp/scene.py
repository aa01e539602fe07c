"""Grasping scenes (the grasp tasks): a mug or a box on a table beside a distractor, seen in depth, and
the ground-truth grasp affordance at every pixel's hit point.

Why: J compares the predicted affordance with this image, so both come from one trace of the
scene built from phi = [object_x, object_y, rotation, distractor_y] (m, m, rad, m).
Our choices where only sizes are given: every solid rests on the table (z = -0.04); the mug's
bottom is 0.05 thick; the handle is a 0.24 x 0.06 x 0.30 box (rounding 0.02) minus a 0.12 x 0.2
x 0.18 hole, along the body's +x; boxes are rounded by 0.05. Grasp points (body frame, rotated
by phi's angle about +z): mug = the whole handle (distance to its ring solid, 0 on it); box =
the vertical centre lines z in [0.06, 0.36] of its two broad (+-y) faces, (0, +-0.1, z). Sets,
not points: with single points the all-zero prediction met J* on most prior draws (measured).
Affordance = w_obj(p) exp(-10 distance to the grasp set) at hit points p on the objects, w_obj =
the object's smooth-union weight (the distractor reads 0, as in the reference's colour blend),
0 on the table and the sky. Fingers (the 6-d head's target, in the world frame): body points mug
(0.45, +-0.05, 0.21), box (0, +-0.1, 0.21).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from envs.render import (Box, Cylinder, Group, Plane, RenderConfig, Scene, Subtract, look_at,
                         trace)
from envs.render.sdf import box_distance, scene_terms, smooth_subtract

Array = jax.Array
OBJECTS = ("mug", "box")
TABLE_Z = -0.04
SCENE_SHARPNESS = 50.0
AFFORDANCE_DECAY = 10.0       # 1/m in exp(-decay * distance)
DEPTH_MAX = 2.0               # m; depth beyond it (and misses) reads 0
CAMERA_POSITION = (-1.0, 0.0, 1.0)
CAMERA_TARGET = (0.0, 0.0, 0.0)
CAMERA_FOV = jnp.pi / 2       # focal 0.1, sensor 0.1
SCENE_TOP = 0.6               # m; no solid reaches above it (distractor top 0.56)
MUG_RADIUS, MUG_HEIGHT, MUG_INNER, MUG_BOTTOM = 0.3, 0.5, 0.25, 0.05
BOX_SIZE = (0.5, 0.2, 0.5)
DISTRACTOR_SIZE = (0.3, 0.3, 0.6)
DISTRACTOR_X = -0.6
# grasp points and finger positions in the body frame (x, y, z), z in world height
# box grasp set: the vertical centre lines of its two broad faces (body frame segments)
BOX_GRASP_SEGMENTS = (((0.0, 0.1, 0.06), (0.0, 0.1, 0.36)), ((0.0, -0.1, 0.06), (0.0, -0.1, 0.36)))
FINGERS = {"mug": ((0.45, 0.05, 0.21), (0.45, -0.05, 0.21)),
           "box": ((0.0, 0.1, 0.21), (0.0, -0.1, 0.21))}


# March the exact min union (then refine on the smooth one, RenderConfig.hard_min_march): the
# box's render in 0.6x the time. On the experiments' 1000 test samples no failure verdict changes
# and J stays within 0.3 %; 19 of 4.1 M pixels move by over 1 mm (silhouette rays that pass within
# the hit tolerance). Not the mug: the smooth union's 2 cm fillet where the handle meets the cup
# turns rays that graze it into misses under the exact min (609 of 409,600 pixels over 1 mm on
# 100 test samples, up to 1.3 m; benchmarks/results/march_union.json).
HARD_MIN_MARCH = {"box": True, "mug": False}
# Which rays march on when (trace.march). The box: after 16 steps the rays still moving, 256 at
# a time. The mug, whose smooth march costs more per step: compactions after 8, 16 and 40 steps
# (512, 128, 64 at a time), and rays whose last step was at most 1e-5 m (converging hits) stop
# there. Its render in 0.69x the time; on 100 test samples no depth moves by 1 mm (at most
# 7.7e-5 m, 20 of 409,600 pixels over 1e-6 m; benchmarks/results/march_schedule.json).
# The box's render took 1.19x with the mug's schedule, so it keeps its one compaction.
MARCH_SCHEDULE = {
    "box": dict(march_compact_after=16, march_chunk=256),
    "mug": dict(march_compact_after=8, march_chunk=512, march_restages=((16, 128), (40, 64)),
                march_min_step=1e-5),
}


def render_config(kind: str, **overrides) -> RenderConfig:
    """The `kind` scene's render: 64 x 64, 100 march steps, max 20 m, sharpness 50;
    no shadows (depth only); the march compacted as MARCH_SCHEDULE says (the render in about
    half the time; the box's is the same 100-step march, the mug's stops converged hits a few
    steps early, within 1e-4 m). A shorter `march_steps` keeps the compactions that come before
    it (unless `march_restages` is given too)."""
    if kind not in OBJECTS:
        raise ValueError(f"unknown grasp object {kind!r}; known: {', '.join(OBJECTS)}")
    base = dict(width=64, height=64, march_steps=100, shadow_steps=0, sharpness=SCENE_SHARPNESS,
                max_dist=20.0, scene_top=SCENE_TOP, miss_depth=0.0, hard_min_march=HARD_MIN_MARCH[kind],
                **MARCH_SCHEDULE[kind])
    base.update(overrides)
    if "march_restages" not in overrides:
        base["march_restages"] = tuple(st for st in base.get("march_restages", ())
                                       if st[0] < base["march_steps"])
    return RenderConfig(**base)


def camera():
    return look_at(jnp.asarray(CAMERA_POSITION, jnp.float32), CAMERA_TARGET, fov_y=CAMERA_FOV)


def _f(*values) -> Array:
    return jnp.asarray(values, jnp.float32)


def _mug_parts() -> tuple:
    """Body-frame mug: open cylinder (smooth subtraction) plus a handle with a hole."""
    zc = TABLE_Z + 0.5 * MUG_HEIGHT
    grey = _f(0.8, 0.8, 0.8)
    wall = Cylinder(_f(0.0, 0.0, zc), _f(MUG_RADIUS), _f(0.5 * MUG_HEIGHT), grey)
    inner = Cylinder(_f(0.0, 0.0, zc + MUG_BOTTOM), _f(MUG_INNER), _f(0.5 * MUG_HEIGHT), grey)
    handle = Box(_f(0.35, 0.0, zc), _f(0.12, 0.03, 0.15), _f(0.02), grey)
    hole = Box(_f(0.37, 0.0, zc), _f(0.06, 0.1, 0.09), _f(0.02), grey)
    return (Subtract(wall, inner, SCENE_SHARPNESS), Subtract(handle, hole, SCENE_SHARPNESS))


def _box_parts() -> tuple:
    half = 0.5 * jnp.asarray(BOX_SIZE, jnp.float32)
    return (Box(_f(0.0, 0.0, TABLE_Z + half[2]), half, _f(0.05), _f(0.8, 0.8, 0.8)),)


class GraspScene(NamedTuple):
    """scene (renderer Scene: target group first, distractor last); n_target = its leaf terms."""
    scene: Scene
    n_target: int


def make_scene(kind: str, phi: Array) -> GraspScene:
    """Scene of `kind` ("mug" | "box") for phi (4,) = [x, y, rotation, distractor_y]."""
    parts = {"mug": _mug_parts, "box": _box_parts}[kind]()
    target = Group(jnp.stack([phi[0], phi[1], phi[2]]), parts)
    dz = 0.5 * DISTRACTOR_SIZE[2]
    distractor = Box(jnp.stack([jnp.float32(DISTRACTOR_X), phi[3], jnp.float32(TABLE_Z + dz)]),
                     0.5 * jnp.asarray(DISTRACTOR_SIZE, jnp.float32), _f(0.05), _f(0.3, 0.3, 0.9))
    ground = Plane(_f(0.0, 0.0, TABLE_Z), _f(0.0, 0.0, 1.0), _f(0.5, 0.4, 0.3))
    return GraspScene(Scene((target, distractor), ground=ground), len(parts))


def body_to_world(points, phi: Array) -> Array:
    """(k, 3) body-frame points -> world, posed by phi's (x, y, rotation)."""
    pts = jnp.asarray(points, jnp.float32)
    c, s = jnp.cos(phi[2]), jnp.sin(phi[2])
    x = phi[0] + c * pts[:, 0] - s * pts[:, 1]
    y = phi[1] + s * pts[:, 0] + c * pts[:, 1]
    return jnp.stack([x, y, pts[:, 2]], axis=1)


def fingers(kind: str, phi: Array) -> Array:
    """(6,) world positions of the two fingers of the grasp: the head's regression target."""
    return body_to_world(FINGERS[kind], phi).reshape(-1)


def grasp_distance(kind: str, phi: Array, p) -> Array:
    """Distance (m) from world points p (Vec3) to the grasp set: mug = the handle (ring) solid,
    box = the two broad faces' vertical centre lines."""
    if kind == "mug":
        dx, dy = p[0] - phi[0], p[1] - phi[1]
        c, s = jnp.cos(phi[2]), jnp.sin(phi[2])
        local = (c * dx + s * dy, c * dy - s * dx, p[2])
        handle = _mug_parts()[1]
        d = smooth_subtract(box_distance(handle.base, local), box_distance(handle.cut, local),
                            SCENE_SHARPNESS)
        return jnp.maximum(d, 0.0)
    sq = [_segment_sq_distance(p, body_to_world(seg, phi)) for seg in BOX_GRASP_SEGMENTS]
    return jnp.sqrt(jnp.minimum(sq[0], sq[1]) + 1e-8)


def _segment_sq_distance(p, ends: Array) -> Array:
    """Squared distance from points p (Vec3) to the segment ends (2, 3)."""
    a, b = ends[0], ends[1]
    ab = b - a
    rel = [p[i] - a[i] for i in range(3)]
    s = jnp.clip(sum(rel[i] * ab[i] for i in range(3)) / (jnp.sum(ab * ab) + 1e-12), 0.0, 1.0)
    return sum((rel[i] - s * ab[i]) ** 2 for i in range(3))


class Observation(NamedTuple):
    """depth (H, W) m (0 beyond DEPTH_MAX / no hit), affordance (H, W) in [0, 1]."""
    depth: Array
    affordance: Array


def observe(kind: str, phi: Array, cfg: RenderConfig) -> Observation:
    """Trace the scene once: depth image and ground-truth affordance at the hit points."""
    gs = make_scene(kind, phi)
    h = trace(gs.scene, camera(), cfg)
    cos = sum(h.dirs[i] * h.forward[i] for i in range(3))
    depth = h.t * cos
    hit = (h.on_object | h.on_ground) & (h.t < cfg.max_dist) & (depth < DEPTH_MAX)
    depth = jnp.where(hit, depth, 0.0)
    p = tuple(h.origin[i] + jnp.where(h.on_object, h.t, 0.0) * h.dirs[i] for i in range(3))
    dists = jnp.stack([d for d, _ in scene_terms(gs.scene.objects, p)])   # (terms, H, W)
    weight = jnp.sum(jax.nn.softmax(-cfg.sharpness * dists, axis=0)[:gs.n_target], axis=0)
    aff = weight * jnp.exp(-AFFORDANCE_DECAY * grasp_distance(kind, phi, p))
    return Observation(depth, jnp.where(h.on_object & (depth > 0.0), aff, 0.0))
