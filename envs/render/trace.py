"""Sphere tracing with a fixed step budget and its implicit gradient at the hit point.

Why: backpropagating through a march costs 3-4x more than one corrected step: the march runs under
stop_gradient, then t* = t - f(o + t d) / (grad f . d) carries the exact implicit-function gradient.
"""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp

from envs.render.sdf import Plane, Vec3

Array = jax.Array
DistanceFn = Callable[[Vec3], Array]  # Vec3 of (...) arrays -> (...) distances


def along(origin, dirs: Vec3, t: Array) -> Vec3:
    """o + t d (Vec3); origin (3,) or Vec3."""
    return tuple(origin[i] + t * dirs[i] for i in range(3))


def ray_plane(origin, dirs: Vec3, plane: Plane) -> Array:
    """Distance along each ray to `plane` from its outside, +inf where it is never hit."""
    n = plane.normal
    denom = dirs[0] * n[0] + dirs[1] * n[1] + dirs[2] * n[2]
    height = sum((origin[i] - plane.point[i]) * n[i] for i in range(3))
    valid = (denom < -1e-9) & (height >= 0.0)
    t = -height / jnp.where(valid, denom, -1.0)
    return jnp.where(valid, t, jnp.inf)


def slab_exit(z0, dz: Array, top: float | None, far: float) -> Array:
    """Distance at which a ray from height z0 with vertical direction dz leaves z < top for good
    (no object lies above `top`), capped at `far`; `far` everywhere when top is None."""
    if top is None:
        return jnp.full_like(dz, far)
    up = dz > 1e-9
    t = jnp.where(up, (top - z0) / jnp.where(up, dz, 1.0), far)
    return jnp.clip(t, 0.0, far)


def slab_entry(z0, dz: Array, top: float | None) -> Array:
    """Distance at which a ray from above `top` descends to it (0 when it starts below)."""
    if top is None:
        return jnp.zeros_like(dz)
    down = (dz < -1e-9) & (z0 > top)
    return jnp.where(down, (top - z0) / jnp.where(down, dz, -1.0), 0.0)


def march(dist: DistanceFn, origin, dirs: Vec3, t_near: Array, t_far: Array, steps: int) -> Array:
    """Sphere tracing: t <- min(t + f(o + t d), t_far), `steps` times (call under stop_gradient)."""
    def body(_, t):
        return jnp.minimum(t + dist(along(origin, dirs, t)), t_far)
    return jax.lax.fori_loop(0, steps, body, t_near)


def refine_hit(dist: DistanceFn, dist_const: DistanceFn, origin, dirs: Vec3, t0: Array,
               hit: Array, grazing_cos: float, eps: float = 1e-3) -> Array:
    """One Newton step t* = t0 - f(x(t0)) / (grad f . d) at hit rays (t0 elsewhere).

    `dist` depends on the differentiated parameters, `dist_const` is the same function on
    stop_gradient'ed ones; t0 carries no gradient.  Hence dt*/dθ = -(df/dθ) / (grad f . d): the
    implicit-function gradient, exact at a converged hit (grad f . d by a central difference of
    step `eps` along the ray: error O(eps^2); a jvp compiles 3x slower).  grad f . d is capped at
    -grazing_cos so grazing rays get a finite (there: smaller than exact) gradient."""
    const = jax.lax.stop_gradient
    t0 = const(t0)
    o_c, d_c = const(origin), tuple(const(d) for d in dirs)
    offs = jnp.asarray([eps, -eps], t0.dtype).reshape((2,) + (1,) * t0.ndim)
    f2 = dist_const(along(o_c, d_c, t0[None] + offs))
    slope = jnp.minimum((f2[0] - f2[1]) / (2.0 * eps), -grazing_cos)
    f = dist(along(origin, dirs, t0))
    return t0 - jnp.where(hit, f, 0.0) / slope


def isolated(fn: Callable, *args):
    """fn(*args) inside an always-taken lax.cond: a computation boundary XLA does not fuse across.

    Why: XLA's CPU fusion otherwise copies a whole-scene distance chain into every consumer (7x
    longer compiles) and fuses multi-output loop bodies badly (the prototype: shadow loop 3.5x
    slower).  The predicate is data-dependent (x == x) so it is not folded away; both branches
    are `fn`, so the value is fn(*args) even for NaN inputs."""
    leaf = jax.tree_util.tree_leaves(args)[0]
    probe = jnp.ravel(leaf)[0]
    return jax.lax.cond(probe == probe, fn, fn, *args)
