"""Pinhole camera with look-at and its primary rays (pure JAX, differentiable in every field).

Why: tasks place the camera from a vehicle's pose; gradients of the image w.r.t. the pose flow
through the ray origin and directions (images are (height, width), row 0 at the top).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from envs.render.sdf import Vec3

Array = jax.Array


class Camera(NamedTuple):
    """position (3,), target (3,) looked at, up (3,) world up hint, fov_y () vertical field of view
    in radians.  Resolution is not here: it comes from RenderConfig (static)."""
    position: Array
    target: Array
    up: Array
    fov_y: Array


def look_at(position, target, up=(0.0, 0.0, 1.0), fov_y=jnp.pi / 2) -> Camera:
    """Camera from plain values (arrays or floats)."""
    position = jnp.asarray(position)
    return Camera(position, jnp.asarray(target, position.dtype), jnp.asarray(up, position.dtype),
                  jnp.asarray(fov_y, position.dtype))


def _normalize(v: Array) -> Array:
    return v / jnp.sqrt(jnp.sum(v * v) + 1e-12)


def camera_basis(camera: Camera) -> tuple[Array, Array, Array]:
    """(right, down, forward), each (3,) unit: forward toward the target, right = forward x up."""
    forward = _normalize(camera.target - camera.position)
    right = _normalize(jnp.cross(forward, camera.up))
    down = jnp.cross(forward, right)
    return right, down, forward


def camera_rays(camera: Camera, width: int, height: int) -> tuple[Array, Vec3, Array]:
    """(origin (3,), unit directions Vec3 of (height, width) arrays, forward (3,)) through pixel
    centres; the horizontal field of view follows from the aspect ratio (square pixels)."""
    right, down, forward = camera_basis(camera)
    dtype = camera.position.dtype
    half = jnp.tan(0.5 * camera.fov_y)
    u = ((jnp.arange(width, dtype=dtype) + 0.5) / width * 2.0 - 1.0) * half * (width / height)
    v = ((jnp.arange(height, dtype=dtype) + 0.5) / height * 2.0 - 1.0) * half
    u, v = u[None, :], v[:, None]
    comps = [forward[i] + u * right[i] + v * down[i] for i in range(3)]
    inv = 1.0 / jnp.sqrt(comps[0] ** 2 + comps[1] ** 2 + comps[2] ** 2)
    return camera.position, (comps[0] * inv, comps[1] * inv, comps[2] * inv), forward
