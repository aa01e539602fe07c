"""Car models shared by the AV tasks: kinematic bicycle, discrete LQR, waypoint tracking.

Why: highway, intersection and highway_car drive the same bicycle (the paper's Sec. VI-B and VII-A); the other
cars track a linearly interpolated waypoint path with an LQR gain designed once, in numpy.
State s = [x, y, yaw, v] (m, m, rad, m/s); action u = [acceleration m/s^2, steering rad].
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

Array = jax.Array


@dataclasses.dataclass(frozen=True)
class Bicycle:
    """Kinematic bicycle limits (static): axle length, dt, action and speed bounds."""
    axle_length: float = 1.0
    dt: float = 0.1
    max_accel: float = 2.0
    max_steer: float = 0.1
    min_speed: float = 0.0
    max_speed: float = 20.0


def clip_action(car: Bicycle, u: Array) -> Array:
    """u: (..., 2) clipped to |a| <= max_accel, |delta| <= max_steer."""
    lim = jnp.asarray([car.max_accel, car.max_steer], u.dtype)
    return jnp.clip(u, -lim, lim)


def bicycle_step(car: Bicycle, s: Array, u: Array) -> Array:
    """One explicit Euler step of s: (..., 4) under u: (..., 2) (clipped here), batched."""
    u = clip_action(car, u)
    x, y, yaw, v = s[..., 0], s[..., 1], s[..., 2], s[..., 3]
    a, delta = u[..., 0], u[..., 1]
    x = x + v * jnp.cos(yaw) * car.dt
    y = y + v * jnp.sin(yaw) * car.dt
    yaw = yaw + v * jnp.tan(delta) / car.axle_length * car.dt
    v = jnp.clip(v + a * car.dt, car.min_speed, car.max_speed)
    return jnp.stack([x, y, yaw, v], axis=-1)


def linearised(car: Bicycle, yaw: float, speed: float) -> tuple[np.ndarray, np.ndarray]:
    """(A (4, 4), B (4, 2)) of bicycle_step about heading `yaw` and `speed`, zero steering."""
    dt = car.dt
    a = np.eye(4)
    a[0, 2], a[0, 3] = -speed * np.sin(yaw) * dt, np.cos(yaw) * dt
    a[1, 2], a[1, 3] = speed * np.cos(yaw) * dt, np.sin(yaw) * dt
    b = np.zeros((4, 2))
    b[2, 1] = speed * dt / car.axle_length
    b[3, 0] = dt
    return a, b


def dlqr(a: np.ndarray, b: np.ndarray, q: np.ndarray, r: np.ndarray,
         iterations: int = 10_000, tol: float = 1e-12) -> np.ndarray:
    """Gain K (m, n) of the infinite-horizon discrete LQR u = -K x (Riccati fixed point, numpy)."""
    p = q.copy()
    for _ in range(iterations):
        k = np.linalg.solve(r + b.T @ p @ b, b.T @ p @ a)
        p_next = q + a.T @ p @ (a - b @ k)
        if np.max(np.abs(p_next - p)) < tol * max(1.0, np.max(np.abs(p))):
            p = p_next
            break
        p = p_next
    return np.linalg.solve(r + b.T @ p @ b, b.T @ p @ a)


def lqr_gain(car: Bicycle, yaw: float, speed: float) -> np.ndarray:
    """The reference's gain for a car tracking at (yaw, speed): dlqr with Q = I, R = I."""
    a, b = linearised(car, yaw, speed)
    return dlqr(a, b, np.eye(4), np.eye(2))


def linear_interpolate(points: Array, t: Array) -> Array:
    """points: (n, d) at progress 0, 1/(n-1), ..., 1; t in [0, 1] (clipped) -> (d,) on the polyline."""
    n = points.shape[0]
    u = jnp.clip(t, 0.0, 1.0) * (n - 1)
    i = jnp.clip(jnp.floor(u).astype(jnp.int32), 0, n - 2)
    w = u - i
    return (1.0 - w) * points[i] + w * points[i + 1]


def track_reference(gain: Array, s: Array, reference: Array) -> Array:
    """u = -K (s - reference), yaw error wrapped to (-pi, pi]; gain (2, 4), s and reference (4,)."""
    err = s - reference
    err = err.at[2].set(jnp.arctan2(jnp.sin(err[2]), jnp.cos(err[2])))
    return -gain @ err
