"""Sphere tracing with a fixed step budget and its implicit gradient at the hit point.

Why: backpropagating through a march costs 3-4x more than one corrected step: the march runs under
stop_gradient, then t* = t - f(o + t d) / (grad f . d) carries the exact implicit-function gradient.
"""

from __future__ import annotations

import functools
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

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


def march(dist: DistanceFn, origin, dirs: Vec3, t_near: Array, t_far: Array, steps: int,
          compact_after: int = 0, chunk: int = 512, restages: tuple = (),
          min_step: float = 0.0) -> Array:
    """Sphere tracing: t <- min(t + f(o + t d), t_far), `steps` times (call under stop_gradient).

    compact_after > 0: every ray takes the first `compact_after` steps; then only the rays whose
    last step still moved them take the remaining ones, `chunk` rays at a time (a ray whose step
    left t unchanged is a fixed point of the march). Same t in exact arithmetic; the rounding may
    differ by an ulp from the full march, because XLA compiles the two loops differently.
    restages: later (step, chunk) pairs, each a new compaction of the rays still moving then.
    min_step > 0: a ray whose last step moved it by at most min_step also stops at a compaction
    (a converging hit whose remaining steps are each below it; 0: only rays that stayed put).
    Compaction needs one origin (3,) for all rays (a camera), not a Vec3 of per-ray origins."""
    def body(t, far, dirs_):
        return jnp.minimum(t + dist(along(origin, dirs_, t)), far)

    if compact_after > 0 and chunk < 1:
        raise ValueError(f"march_chunk must be >= 1 when march_compact_after > 0, got {chunk}")
    if not 0 < compact_after < steps:
        if restages:
            raise ValueError(f"march_restages {tuple(restages)} need a first compaction: "
                             f"0 < march_compact_after < march_steps={steps}, got {compact_after}")
        return jax.lax.fori_loop(0, steps, lambda _, t: body(t, t_far, dirs), t_near)
    if isinstance(origin, tuple) or jnp.shape(origin) != (3,):
        raise ValueError("a compacted march takes one origin of shape (3,), not per-ray origins")
    stages = ((compact_after, chunk),) + tuple(tuple(st) for st in restages)
    _check_stages(stages, steps, min_step)
    t = jax.lax.fori_loop(0, compact_after - 1, lambda _, t: body(t, t_far, dirs), t_near)
    t_next = body(t, t_far, dirs)
    shape = t_next.shape
    flat_t, flat_far = t_next.reshape(-1), jnp.broadcast_to(t_far, shape).reshape(-1)
    flat_dirs = tuple(jnp.broadcast_to(d, shape).reshape(-1) for d in dirs)
    flat_prev = t.reshape(-1)  # each ray's t one step before flat_t
    n = flat_t.shape[0]
    ends = [start for start, _ in stages[1:]] + [steps]
    for (start, size), end in zip(stages, ends):
        last = end == steps
        if min_step > 0.0:
            moving = jnp.abs(flat_t - flat_prev) > min_step
        else:
            moving = flat_t != flat_prev
        # indices of the moving rays first, padded with n (no ray) to whole chunks
        order = jnp.nonzero(moving, size=-(-n // size) * size, fill_value=n)[0].astype(jnp.int32)
        n_moving = jnp.sum(moving, dtype=jnp.int32)

        def one_chunk(carry, order=order, size=size, steps_here=end - start, last=last):
            i, ts = carry[:2]
            idx = jax.lax.dynamic_slice(order, (i * size,), (size,))
            sub_dirs = tuple(d.at[idx].get(mode="fill", fill_value=0.0) for d in flat_dirs)
            sub_far = flat_far.at[idx].get(mode="fill", fill_value=0.0)
            sub_t = ts.at[idx].get(mode="fill", fill_value=0.0)
            run = lambda k, t: jax.lax.fori_loop(0, k, lambda _, t: body(t, sub_far, sub_dirs), t)  # noqa: E731
            if last:
                return i + 1, ts.at[idx].set(run(steps_here, sub_t), mode="drop")
            sub_prev = run(steps_here - 1, sub_t)
            return (i + 1, ts.at[idx].set(body(sub_prev, sub_far, sub_dirs), mode="drop"),
                    carry[2].at[idx].set(sub_prev, mode="drop"))

        def more(carry, size=size, n_moving=n_moving):
            return carry[0] * size < n_moving

        if last:
            _, flat_t = jax.lax.while_loop(more, one_chunk, (jnp.int32(0), flat_t))
        else:  # a ray that stops here must not count as moving at the next compaction
            prev = jnp.where(moving, flat_prev, flat_t)
            _, flat_t, flat_prev = jax.lax.while_loop(more, one_chunk, (jnp.int32(0), flat_t, prev))
    return flat_t.reshape(shape)


def _check_stages(stages: tuple, steps: int, min_step: float) -> None:
    """The compactions' (step, chunk) pairs: steps increasing inside (0, steps), chunks >= 1."""
    if min_step < 0.0:
        raise ValueError(f"march_min_step must be >= 0, got {min_step}")
    previous = 0
    for start, size in stages:
        if not previous < start < steps:
            raise ValueError(f"march_restages {stages[1:]}: each step must lie after the one before "
                             f"(march_compact_after first) and below march_steps={steps}")
        if size < 1:
            raise ValueError(f"march_restages {stages[1:]}: chunks must be >= 1, got {size}")
        previous = start


def refine_hit(dist: DistanceFn, dist_const: DistanceFn, origin, dirs: Vec3, t0: Array,
               hit: Array, grazing_cos: float, eps: float = 1e-3) -> Array:
    """One Newton step t* = t0 - f(x(t0)) / (grad f . d) at hit rays (t0 elsewhere).

    `dist` depends on the differentiated parameters, `dist_const` is the same function on
    stop_gradient'ed ones; t0 carries no gradient.  Hence dt*/dθ = -(df/dθ) / (grad f . d): the
    implicit-function gradient, exact at a converged hit (grad f . d by a central difference of
    step `eps` along the ray: error O(eps^2); a jvp compiles slower).  grad f . d is capped at
    -grazing_cos so grazing rays get a finite (there: smaller than exact) gradient."""
    const = jax.lax.stop_gradient
    t0 = const(t0)
    slope = hit_slope(dist_const, const(origin), tuple(const(d) for d in dirs), t0,
                      grazing_cos, eps)
    f = dist(along(origin, dirs, t0))
    return t0 - jnp.where(hit, f, 0.0) / slope


def hit_slope(dist_const: DistanceFn, origin, dirs: Vec3, t0: Array, grazing_cos: float,
              eps: float) -> Array:
    """min(grad f . d, -grazing_cos) at o + t0 d by a central difference (no gradient)."""
    offs = jnp.asarray([eps, -eps], t0.dtype).reshape((2,) + (1,) * t0.ndim)
    f2 = dist_const(along(origin, dirs, t0[None] + offs))
    return jnp.minimum((f2[0] - f2[1]) / (2.0 * eps), -grazing_cos)


def _cond(fn: Callable, *args, shapes=None):
    """fn(*args) inside an always-taken lax.cond on a data-dependent predicate (x == x); the other
    branch (a NaN probe) returns NaNs of fn's output shapes instead of a second copy of fn."""
    leaf = jax.tree_util.tree_leaves(args)[0]
    probe = jnp.ravel(leaf)[0]
    if shapes is None:  # trace fn once; the taken branch replays its jaxpr
        closed, shapes = jax.make_jaxpr(fn, return_shape=True)(*args)
        out_tree = jax.tree_util.tree_structure(shapes)

        def fn(*a):
            flat = jax.core.eval_jaxpr(closed.jaxpr, closed.consts, *jax.tree_util.tree_leaves(a))
            return jax.tree_util.tree_unflatten(out_tree, flat)

    def nan(*_):
        return jax.tree_util.tree_map(
            lambda s: jnp.full(s.shape, jnp.nan, s.dtype) if jnp.issubdtype(s.dtype, jnp.inexact)
            else jnp.zeros(s.shape, s.dtype), shapes)
    return jax.lax.cond(probe == probe, fn, nan, *args)


def _is_float(x) -> bool:
    return jnp.issubdtype(jnp.result_type(x), jnp.inexact)


@functools.partial(jax.custom_vjp, nondiff_argnums=(0,))
def _isolated(fn: Callable, *args):
    return _cond(fn, *args)


def _isolated_fwd(fn: Callable, *args):
    return _cond(fn, *args), args


def _isolated_bwd(fn: Callable, args, ct):
    """Recompute fn and pull `ct` back through it, inside its own always-taken cond; cotangents
    only for float leaves (float0 zeros for masks / integers, built outside the cond)."""
    leaves, treedef = jax.tree_util.tree_flatten(args)
    is_f = [_is_float(x) for x in leaves]
    fl = [x for x, f in zip(leaves, is_f) if f]

    def back(fl, ct):
        def call(*fl_args):
            it2 = iter(fl_args)
            full = [next(it2) if f else x for x, f in zip(leaves, is_f)]
            return fn(*jax.tree_util.tree_unflatten(treedef, full))
        _, vjp = jax.vjp(call, *fl)
        # materialise the recomputed residuals before the backward ops use them: otherwise XLA
        # fuses (copies) the whole-scene forward chain into every backward consumer
        res, tree = jax.tree_util.tree_flatten(vjp)
        vjp = jax.tree_util.tree_unflatten(tree, jax.lax.optimization_barrier(res))
        return vjp(ct)

    shapes = tuple(jax.ShapeDtypeStruct(jnp.shape(x), jnp.result_type(x)) for x in fl)
    g = iter(_cond(back, fl, ct, shapes=shapes))
    out = [next(g) if f else np.zeros(np.shape(x), jax.dtypes.float0)
           for x, f in zip(leaves, is_f)]
    return tuple(jax.tree_util.tree_unflatten(treedef, out))


_isolated.defvjp(_isolated_fwd, _isolated_bwd)


def isolated(fn: Callable, *args):
    """fn(*args) inside an always-taken lax.cond: a computation boundary XLA does not fuse across.

    Why: XLA's CPU fusion otherwise copies a whole-scene distance chain into every consumer
    (much longer compiles) and fuses multi-output loop bodies into slow loops.  The predicate is data-dependent (x == x) so it is not folded away; fn is traced
    once and only the taken branch holds it (the other returns NaNs, for a NaN probe element,
    whose fn value is NaN in the renderer's uses anyway): one copy of fn in the HLO, not two.

    Reverse mode: a custom VJP keeps only the inputs and recomputes fn in the backward pass,
    again inside one cond.  Linearising the cond itself (JAX's rule) traced and partially
    evaluated both branches, carried the residuals of both out of it (zero-filled for the branch
    not taken) and emitted a second two-branch cond for the transpose: most of the gradient's
    trace time and a large share of its HLO.  Same values, same gradients."""
    return _isolated(fn, *args)
