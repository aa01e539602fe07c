"""The uncontrolled crossing's static geometry (8 walls) and where the ego's camera sits.

Why: the crossing's walls are four L-shaped corner blocks of 15 x 1 x 3 / 1 x 15 x 3 rounded boxes (rounding
0.3) with inner faces at |x| = 7.5 and |y| = 7.5 (a 15 m wide crossing), reaching to +-22.5.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from envs.render import Box

ROAD_HALF_WIDTH = 7.5     # m, inner faces of the corner blocks
BLOCK_REACH = 22.5        # m, outer end of each wall
WALL_LENGTH, WALL_THICKNESS, WALL_HEIGHT = 15.0, 1.0, 3.0
WALL_ROUNDING = 0.3
# Our choice (no height is given): walls stand on the ground (centre z = 1.5, top at 3 m), so the
# collision points at 0.75 x car height (1.61 m) lie inside their height.
WALL_CENTER_Z = 0.5 * WALL_HEIGHT
WALL_COLOR = (0.55, 0.55, 0.6)
# The ego's camera (our choice; the reference's mount is not stored): on the ego's front
# bumper, 1.5 m up, looking along the heading, 90 deg vertical field of view (focal = sensor).
CAMERA_FORWARD, CAMERA_HEIGHT, CAMERA_FOV = 2.15, 1.5, 0.5 * np.pi


def wall_layout() -> np.ndarray:
    """(8, 2, 3) [centre, half size] of the walls: per corner (sx, sy) one wall along x at
    y = sy 8 and one along y at x = sx 8 (inner faces at 7.5, outer ends at 22.5)."""
    mid = ROAD_HALF_WIDTH + 0.5 * WALL_LENGTH          # 15: centre of a 15 m wall
    off = ROAD_HALF_WIDTH + 0.5 * WALL_THICKNESS       # 8: centre of a 1 m thick wall
    half_x = (0.5 * WALL_LENGTH, 0.5 * WALL_THICKNESS, 0.5 * WALL_HEIGHT)
    half_y = (0.5 * WALL_THICKNESS, 0.5 * WALL_LENGTH, 0.5 * WALL_HEIGHT)
    out = []
    for sx in (-1.0, 1.0):
        for sy in (-1.0, 1.0):
            out.append([(sx * mid, sy * off, WALL_CENTER_Z), half_x])
            out.append([(sx * off, sy * mid, WALL_CENTER_Z), half_y])
    return np.asarray(out, np.float32)


def walls(dtype=jnp.float32) -> tuple[Box, ...]:
    """The 8 walls as rounded, axis-aligned Boxes (half sizes include the rounding)."""
    col = jnp.asarray(WALL_COLOR, dtype)
    return tuple(Box(jnp.asarray(c, dtype), jnp.asarray(h, dtype), jnp.asarray(WALL_ROUNDING, dtype),
                     col) for c, h in wall_layout())
