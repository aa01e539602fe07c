"""Depth and RGB images of a Scene seen by a Camera: trace, refine the hit, shade.

Why: one entry point per observation type for tasks; pure functions (the caller jits, with the
RenderConfig static) differentiable w.r.t. scene arrays, camera and light by implicit gradients.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from envs.render.camera import Camera, camera_rays
from envs.render.config import RenderConfig
from envs.render.sdf import Scene, plane_color, scene_color, scene_distance
from envs.render.shade import lambert, normals, soft_shadow
from envs.render.trace import (along, hit_slope, isolated, march, ray_plane, slab_entry,
                               slab_exit)

Array = jax.Array


class RGBD(NamedTuple):
    """depth (height, width) along the camera axis (miss: cfg.miss_depth), rgb (height, width, 3)
    in [0, 1]."""
    depth: Array
    rgb: Array


class Hits(NamedTuple):
    """Per-pixel trace result: t (H, W) distance along the ray (differentiable), object / ground
    masks (H, W) bool, ray origin (3,), directions Vec3, camera forward (3,)."""
    t: Array
    on_object: Array
    on_ground: Array
    origin: Array
    dirs: tuple
    forward: Array


def _distance_fn(scene: Scene, cfg: RenderConfig):
    return lambda p: scene_distance(scene.objects, p, cfg.sharpness)


def trace(scene: Scene, camera: Camera, cfg: RenderConfig) -> Hits:
    """Primary rays: analytic ground, objects sphere-traced in [t_near, min(ground, slab, max)]
    under stop_gradient, then the implicit-gradient correction at object hits."""
    origin, dirs, forward = camera_rays(camera, cfg.width, cfg.height)
    far = jnp.full_like(dirs[0], cfg.max_dist)
    t_ground = far if scene.ground is None else ray_plane(origin, dirs, scene.ground)
    if not scene.objects:
        on_ground = t_ground < cfg.max_dist
        t = jnp.where(on_ground, t_ground, cfg.max_dist)
        return Hits(t, jnp.zeros_like(on_ground), on_ground, origin, dirs, forward)

    const = jax.lax.stop_gradient
    o_c, d_c, s_c = const(origin), tuple(const(d) for d in dirs), const(scene)
    dist_c = _distance_fn(s_c, cfg)
    dist_march = (lambda p: scene_distance(s_c.objects, p, None)) if cfg.hard_min_march else dist_c
    t_far = jnp.minimum(slab_exit(o_c[2], d_c[2], cfg.scene_top, cfg.max_dist), const(t_ground))
    t_near = jnp.minimum(jnp.maximum(slab_entry(o_c[2], d_c[2], cfg.scene_top), cfg.t_min), t_far)
    t0 = march(dist_march, o_c, d_c, t_near, t_far, cfg.march_steps, cfg.march_compact_after,
               cfg.march_chunk, cfg.march_restages, cfg.march_min_step)
    on_object = dist_c(along(o_c, d_c, t0)) < cfg.hit_tol
    # the implicit correction (trace.refine_hit), split so that the backward pass recomputes one
    # scene evaluation (f at the hit) and not the slope's two (they carry no gradient)
    slope = isolated(lambda sc, o, d, t: hit_slope(_distance_fn(sc, cfg), o, d, t,
                                                   cfg.grazing_cos, cfg.normal_eps),
                     s_c, o_c, d_c, t0)
    f_hit = isolated(lambda sc, o, d, t: _distance_fn(sc, cfg)(along(o, d, t)),
                     scene, origin, dirs, t0)
    t_obj = t0 - jnp.where(on_object, f_hit, 0.0) / slope
    on_ground = ~on_object & (t_ground < cfg.max_dist)
    t = jnp.where(on_object, t_obj, jnp.where(on_ground, t_ground, cfg.max_dist))
    return Hits(t, on_object, on_ground, origin, dirs, forward)


def _depth(h: Hits, cfg: RenderConfig) -> Array:
    cos = h.dirs[0] * h.forward[0] + h.dirs[1] * h.forward[1] + h.dirs[2] * h.forward[2]
    depth = h.t * cos
    hit = (h.on_object | h.on_ground) & (h.t < cfg.max_dist)
    return jnp.where(hit, depth, cfg.miss_depth)


def render_depth(scene: Scene, camera: Camera, cfg: RenderConfig) -> Array:
    """Depth image (height, width): distance along the camera axis, cfg.miss_depth on misses."""
    return _depth(trace(scene, camera, cfg), cfg)


def render_rgbd(scene: Scene, camera: Camera, light_dir: Array, cfg: RenderConfig) -> RGBD:
    """Depth and RGB (height, width, 3) with directional light `light_dir` (3,) pointing toward
    the light (normalised here), Lambertian shading and soft shadows from objects."""
    h = trace(scene, camera, cfg)
    light = light_dir / jnp.sqrt(jnp.sum(light_dir * light_dir) + 1e-12)
    p = along(h.origin, h.dirs, h.t)
    if scene.objects:
        dist = _distance_fn(scene, cfg)
        n_obj = isolated(lambda sc, q: normals(_distance_fn(sc, cfg), q, cfg.normal_eps), scene, p)
        albedo = isolated(lambda sc, q: scene_color(sc.objects, q, cfg.sharpness), scene, p)
    else:
        dist = None
        n_obj = albedo = tuple(jnp.zeros_like(h.t) for _ in range(3))
    if scene.ground is not None:
        g_col = plane_color(scene.ground, p)
        sel = lambda a, b: jnp.where(h.on_object, a, b)  # noqa: E731
        n = tuple(sel(n_obj[i], scene.ground.normal[i]) for i in range(3))
        albedo = tuple(sel(albedo[i], g_col[i]) for i in range(3))
    else:
        n = n_obj
    if dist is not None and cfg.shadow_steps > 0:
        lift = 2.0 * cfg.hit_tol
        start = tuple(p[i] + lift * n[i] for i in range(3))
        shadow_dist = ((lambda q: scene_distance(scene.objects, q, None)) if cfg.hard_min_shadow
                       else dist)
        visible = soft_shadow(shadow_dist, start, light, cfg)
    else:
        visible = jnp.ones_like(h.t)
    rgb = lambert(albedo, n, light, visible, cfg.ambient)
    hit = (h.on_object | h.on_ground) & (h.t < cfg.max_dist)
    rgb = jnp.stack([jnp.where(hit, rgb[i], cfg.sky_color[i]) for i in range(3)], axis=-1)
    return RGBD(_depth(h, cfg), rgb)
