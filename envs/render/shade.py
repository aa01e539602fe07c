"""Surface normals, soft shadows and Lambertian shading at hit points (pure JAX).

Why: RGB observations need light direction effects; the shadow march is differentiated step by
step (its samples move with the scene), which is the exact derivative of the shadow value computed.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from envs.render.config import RenderConfig
from envs.render.sdf import Vec3
from envs.render.trace import DistanceFn, along, slab_exit

Array = jax.Array
_TETRA = ((1.0, -1.0, -1.0), (-1.0, -1.0, 1.0), (-1.0, 1.0, -1.0), (1.0, 1.0, 1.0))


def normals(dist: DistanceFn, p: Vec3, eps: float) -> Vec3:
    """Unit outward normals by the tetrahedron rule: sum_k k f(p + eps k), the 4 offsets stacked
    into one distance call (a 4x smaller graph than 4 calls: XLA compiles it much faster)."""
    k = jnp.asarray(_TETRA, p[0].dtype).reshape((4, 3) + (1,) * p[0].ndim)
    f = dist(tuple(p[i][None] + eps * k[:, i] for i in range(3)))
    acc = [jnp.sum(k[:, i] * f, axis=0) for i in range(3)]
    inv = 1.0 / jnp.sqrt(acc[0] ** 2 + acc[1] ** 2 + acc[2] ** 2 + 1e-20)
    return tuple(a * inv for a in acc)


def soft_shadow(dist: DistanceFn, p: Vec3, light: Array, cfg: RenderConfig) -> Array:
    """Light visibility in [0, 1] from p toward unit `light` (3,): min over a fixed-budget march of
    hardness * f / s (penumbra estimate).  Rays leaving the scene slab stop marching (sky)."""
    s_far = slab_exit(p[2], jnp.broadcast_to(light[2], p[2].shape), cfg.scene_top, cfg.max_dist)
    s0 = jnp.minimum(jnp.full_like(p[0], cfg.shadow_start), s_far)

    @jax.checkpoint
    def step(carry, _):
        s, res = carry
        h = dist(along(p, (light[0], light[1], light[2]), s))
        res = jnp.minimum(res, cfg.shadow_hardness * h / jnp.maximum(s, 1e-6))
        s = jnp.minimum(s + jnp.clip(h, cfg.shadow_min_step, cfg.shadow_max_step), s_far)
        return (s, res), None

    (_, res), _ = jax.lax.scan(step, (s0, jnp.ones_like(p[0])), None, length=cfg.shadow_steps)
    return jnp.clip(res, 0.0, 1.0)


def lambert(albedo: Vec3, n: Vec3, light: Array, visibility: Array, ambient: float) -> Vec3:
    """albedo * (ambient + (1 - ambient) * max(n . light, 0) * visibility), per channel."""
    cos = jnp.maximum(n[0] * light[0] + n[1] * light[1] + n[2] * light[2], 0.0)
    shade = ambient + (1.0 - ambient) * cos * visibility
    return tuple(a * shade for a in albedo)
