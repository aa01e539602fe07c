"""Ready-made rigid bodies built from primitives: a car (2 rounded boxes + 4 wheels) posed in 2-D.

Why: the AV tasks draw several identical cars whose (x, y, yaw) are simulation state; one `Group`
per car computes the world-to-car transform once (cheaper than posing each part).
"""

from __future__ import annotations

import jax.numpy as jnp

from envs.render.sdf import Box, Cylinder, Group

CAR_LENGTH, CAR_WIDTH, CAR_HEIGHT = 4.3, 2.8, 2.15
WHEEL_RADIUS, WHEEL_WIDTH = 0.4, 0.3
WHITE = (0.95, 0.95, 0.95)
TYRE = (0.08, 0.08, 0.08)


def car(pose, color=(1.0, 0.5, 0.1), cab_color=WHITE, scale: float = 1.0) -> Group:
    """A car posed by `pose` (3,) = (x, y, yaw) on the ground z = 0: chassis 4.3 x 2.8 x 1.0 at
    height 0.4, cab 3.0 x 2.3 x 0.75 on top, wheels r 0.4 x 0.3 (all times `scale`)."""
    pose = jnp.asarray(pose)
    f = lambda *v: jnp.asarray(v, pose.dtype) * scale  # noqa: E731
    sc = lambda v: jnp.asarray(v * scale, pose.dtype)  # noqa: E731
    col = lambda c: jnp.asarray(c, pose.dtype)  # noqa: E731
    chassis = Box(f(0.0, 0.0, 0.9), f(2.15, 1.4, 0.5), sc(0.1), col(color))
    cab = Box(f(-0.3, 0.0, 1.775), f(1.5, 1.15, 0.375), sc(0.1), col(cab_color))
    wheels = tuple(
        Cylinder(f(sx * 1.3, sy * 1.3, WHEEL_RADIUS), sc(WHEEL_RADIUS), sc(WHEEL_WIDTH / 2),
                 col(TYRE), axis=1)
        for sx in (1.0, -1.0) for sy in (1.0, -1.0))
    return Group(pose, (chassis, cab) + wheels)
