"""Signed-distance primitives, smooth union / subtraction and posed rigid groups (pure JAX).

Why: a scene is a static Python structure (pytree) whose leaves are arrays, so gradients reach every
object's position and size; distances are one elementwise chain that XLA fuses into a single loop.
Points are `Vec3` = (x, y, z) arrays of one shape (structure of arrays: no slicing in the chain).
"""

from __future__ import annotations

import dataclasses
from typing import Any, Sequence

import jax
import jax.numpy as jnp

Array = jax.Array
Vec3 = tuple[Array, Array, Array]
NORM_EPS = 1e-12  # inside square roots: finite gradients at distance 0, invisible in float32/64


def _pytree(cls):
    """Frozen dataclass as a pytree: array fields are leaves, `static` metadata fields jit keys."""
    cls = dataclasses.dataclass(frozen=True)(cls)
    return jax.tree_util.register_dataclass(cls)


def _static(default):
    return dataclasses.field(default=default, metadata=dict(static=True))


@_pytree
class Sphere:
    """|p - center| - radius.  center (3,), radius (), color (3,) RGB in [0, 1]."""
    center: Array
    radius: Array
    color: Array


@_pytree
class Box:
    """Rounded box: outer half extents `half_size` (3,), edge `rounding` (), optional `rot` (3, 3)
    local-to-world rotation (None: axis-aligned, cheaper)."""
    center: Array
    half_size: Array
    rounding: Array
    color: Array
    rot: Any = None


@_pytree
class Cylinder:
    """Capped cylinder along local axis `axis` (0, 1, 2; static): radius (), half_height (),
    optional `rot` (3, 3) local-to-world rotation."""
    center: Array
    radius: Array
    half_height: Array
    color: Array
    rot: Any = None
    axis: int = _static(2)


@_pytree
class Plane:
    """Half-space (p - point) . normal <= 0 (normal (3,) unit).  `checker` (static): square size of
    a soft checkerboard that darkens the colour, None for a plain colour."""
    point: Array
    normal: Array
    color: Array
    checker: float | None = _static(None)


@_pytree
class Subtract:
    """Smooth subtraction: smooth max(d_base, -d_cut), `sharpness` static; colour of `base`."""
    base: Any
    cut: Any
    sharpness: float = _static(50.0)


@_pytree
class Group:
    """Rigid body: `parts` (tuple of primitives in the body frame) posed by `pose` (3,) =
    (x, y, yaw about +z).  The world-to-body transform is computed once for all parts."""
    pose: Array
    parts: tuple


@_pytree
class Scene:
    """`objects`: tuple of primitives / groups, sphere-traced; `ground`: a Plane intersected
    analytically (never marched, never casts shadows) or None."""
    objects: tuple
    ground: Any = None


# --------------------------------------------------------------------------- vector helpers


def _sub(p: Vec3, c: Array) -> Vec3:
    return p[0] - c[0], p[1] - c[1], p[2] - c[2]


def _to_local(p: Vec3, center: Array, rot) -> Vec3:
    """R^T (p - center), unrolled into scalar-times-array products."""
    x, y, z = _sub(p, center)
    if rot is None:
        return x, y, z
    return (rot[0, 0] * x + rot[1, 0] * y + rot[2, 0] * z,
            rot[0, 1] * x + rot[1, 1] * y + rot[2, 1] * z,
            rot[0, 2] * x + rot[1, 2] * y + rot[2, 2] * z)


def _norm3(x, y, z):
    return jnp.sqrt(x * x + y * y + z * z + NORM_EPS)


def yaw_rotation(yaw) -> Array:
    """(3, 3) rotation about +z by `yaw` radians (for `rot` fields)."""
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    z, o = jnp.zeros_like(c), jnp.ones_like(c)
    return jnp.stack([jnp.stack([c, -s, z]), jnp.stack([s, c, z]), jnp.stack([z, z, o])])


# --------------------------------------------------------------------------- distances


def sphere_distance(s: Sphere, p: Vec3) -> Array:
    x, y, z = _sub(p, s.center)
    return _norm3(x, y, z) - s.radius


def box_distance(b: Box, p: Vec3) -> Array:
    x, y, z = _to_local(p, b.center, b.rot)
    r = b.rounding
    qx = jnp.abs(x) - b.half_size[0] + r
    qy = jnp.abs(y) - b.half_size[1] + r
    qz = jnp.abs(z) - b.half_size[2] + r
    outside = _norm3(jnp.maximum(qx, 0.0), jnp.maximum(qy, 0.0), jnp.maximum(qz, 0.0))
    inside = jnp.minimum(jnp.maximum(qx, jnp.maximum(qy, qz)), 0.0)
    return outside + inside - r


def cylinder_distance(c: Cylinder, p: Vec3) -> Array:
    loc = _to_local(p, c.center, c.rot)
    h = loc[c.axis]
    a, b = (loc[i] for i in range(3) if i != c.axis)
    dr = jnp.sqrt(a * a + b * b + NORM_EPS) - c.radius
    dh = jnp.abs(h) - c.half_height
    outside = jnp.sqrt(jnp.maximum(dr, 0.0) ** 2 + jnp.maximum(dh, 0.0) ** 2 + NORM_EPS)
    return jnp.minimum(jnp.maximum(dr, dh), 0.0) + outside


def plane_distance(pl: Plane, p: Vec3) -> Array:
    x, y, z = _sub(p, pl.point)
    return x * pl.normal[0] + y * pl.normal[1] + z * pl.normal[2]


def plane_color(pl: Plane, p: Vec3) -> Vec3:
    """Plane colour at p (3 arrays): plain, or a soft checkerboard (0.6-1.0 brightness) on x, y."""
    if pl.checker is None:
        return tuple(jnp.broadcast_to(pl.color[i], p[0].shape) for i in range(3))
    w = jnp.pi / pl.checker
    tone = 0.8 + 0.2 * jnp.tanh(4.0 * jnp.sin(w * p[0]) * jnp.sin(w * p[1]))
    return tuple(tone * pl.color[i] for i in range(3))


def smooth_max2(a: Array, b: Array, sharpness: float) -> Array:
    """(1/k) log(e^{ka} + e^{kb}) >= max(a, b), within log(2)/k of it."""
    return jnp.logaddexp(sharpness * a, sharpness * b) / sharpness


def smooth_subtract(d_base: Array, d_cut: Array, sharpness: float) -> Array:
    """Smooth version of base minus cut: smooth max(d_base, -d_cut)."""
    return smooth_max2(d_base, -d_cut, sharpness)


def smooth_union(distances: Sequence[Array], sharpness: float) -> Array:
    """-(1/k) log sum exp(-k d_i), unrolled over the list (elementwise, fuses): <= min d_i."""
    return _union_weights(distances, sharpness)[0]


def _union_weights(distances: Sequence[Array], sharpness: float):
    """(softmin, unnormalised weights e^{-k(d_i - m)}, their sum); m = min d_i (no gradient:
    the result does not depend on it)."""
    m = distances[0]
    for d in distances[1:]:
        m = jnp.minimum(m, d)
    m = jax.lax.stop_gradient(m)
    weights = [jnp.exp(-sharpness * (d - m)) for d in distances]
    total = weights[0]
    for w in weights[1:]:
        total = total + w
    return m - jnp.log(total) / sharpness, weights, total


# --------------------------------------------------------------------------- scene evaluation


def _leaves(obj, p: Vec3, out: list) -> None:
    """Append (distance, color (3,) or Vec3) of every leaf term of `obj` at p (groups recurse)."""
    if isinstance(obj, Group):
        dx, dy = p[0] - obj.pose[0], p[1] - obj.pose[1]
        c, s = jnp.cos(obj.pose[2]), jnp.sin(obj.pose[2])
        local = (c * dx + s * dy, c * dy - s * dx, p[2])
        for part in obj.parts:
            _leaves(part, local, out)
    elif isinstance(obj, Subtract):
        inner: list = []
        _leaves(obj.base, p, inner)
        d_base = inner[0][0] if len(inner) == 1 else smooth_union([d for d, _ in inner],
                                                                   obj.sharpness)
        cut: list = []
        _leaves(obj.cut, p, cut)
        d_cut = cut[0][0] if len(cut) == 1 else smooth_union([d for d, _ in cut], obj.sharpness)
        out.append((smooth_subtract(d_base, d_cut, obj.sharpness), inner[0][1]))
    elif isinstance(obj, Sphere):
        out.append((sphere_distance(obj, p), obj.color))
    elif isinstance(obj, Box):
        out.append((box_distance(obj, p), obj.color))
    elif isinstance(obj, Cylinder):
        out.append((cylinder_distance(obj, p), obj.color))
    elif isinstance(obj, Plane):
        out.append((plane_distance(obj, p), plane_color(obj, p) if obj.checker else obj.color))
    else:
        raise TypeError(f"not a scene primitive: {type(obj).__name__}")


def scene_terms(objects: Sequence, p: Vec3) -> list:
    """[(distance, color)] for every leaf primitive of `objects` at p, in order."""
    out: list = []
    for obj in objects:
        _leaves(obj, p, out)
    return out


def scene_distance(objects: Sequence, p: Vec3, sharpness: float | None) -> Array:
    """Smooth-union distance of `objects` at p (same shape as p's arrays); sharpness None: the
    exact union min_i d_i (no exp per term: a cheaper march, >= the smooth union)."""
    terms = scene_terms(objects, p)
    if len(terms) == 1:
        return terms[0][0]
    if sharpness is None:
        m = terms[0][0]
        for d, _ in terms[1:]:
            m = jnp.minimum(m, d)
        return m
    return smooth_union([d for d, _ in terms], sharpness)


def scene_color(objects: Sequence, p: Vec3, sharpness: float) -> Vec3:
    """Colour at p blended with the smooth-union weights softmax(-k d_i) (the gradient of the
    softmin w.r.t. each term), so it is smooth across junctions.  Stacked, not unrolled: it runs
    once per image and an unrolled blend takes XLA about 10x longer to compile."""
    terms = scene_terms(objects, p)
    shape = p[0].shape
    if len(terms) == 1:
        return tuple(jnp.broadcast_to(terms[0][1][i], shape) for i in range(3))
    w = jax.nn.softmax(-sharpness * jnp.stack([d for d, _ in terms]), axis=0)
    return tuple(jnp.sum(w * jnp.stack([jnp.broadcast_to(c[i], shape) for _, c in terms]), axis=0)
                 for i in range(3))
