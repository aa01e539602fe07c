"""A Gaussian-prior wind-force field: Gaussian bumps on a grid over the arena, any even dimension.

Why: phi's wind part. F(p) = scale * sum_ab gx_a(x) gy_b(y) W_ab with W_ab in R^2 ~ N(0, 1),
bumps gx_a(x) = exp(-(x - cx_a)^2 / (2 l^2)) of width l on the grid (same in y); scale makes each
force component's prior std = max_thrust (N) inside the arena; the field decays beyond the grid.
Under the prior F is a smooth Gaussian field with covariance ~ exp(-|p - q|^2 / (4 l^2)).
Rollouts tabulate F once on a lattice (spacing l / 10, 3 l beyond the grid) and interpolate it
bilinearly (relative error ~1e-3): a per-step cost of 4 look-ups instead of nx * ny bumps.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import jax.numpy as jnp
import numpy as np

LATTICE_PER_WIDTH = 10   # lattice nodes per bump width
LATTICE_MARGIN = 3.0     # lattice extends this many bump widths beyond the bump grid


@dataclass(frozen=True)
class WindGrid:
    """Bump centres (nx,) / (ny,) in m, their width (m), the force scale (N) and the lattice
    (origin (2,) m, spacing m, bump values at its nodes: (Lx, nx) and (Ly, ny))."""

    x_centres: np.ndarray
    y_centres: np.ndarray
    width: float
    scale: float
    origin: np.ndarray
    spacing: float
    x_basis: np.ndarray
    y_basis: np.ndarray

    @property
    def shape(self) -> tuple[int, int]:
        return (len(self.x_centres), len(self.y_centres))

    @property
    def dim(self) -> int:
        return 2 * len(self.x_centres) * len(self.y_centres)


def grid_shape(wind_dim: int, width: float, height: float) -> tuple[int, int]:
    """(nx, ny), nx * ny = wind_dim / 2, both >= 2, with the most nearly square grid spacing."""
    if wind_dim < 8 or wind_dim % 2:
        raise ValueError(f"wind_dim must be even and >= 8, got {wind_dim}")
    cells = wind_dim // 2
    pairs = [(a, cells // a) for a in range(2, cells // 2 + 1) if cells % a == 0]
    if not pairs:
        raise ValueError(f"wind_dim / 2 = {cells} must factor as nx * ny with nx, ny >= 2")
    return min(pairs, key=lambda ab: abs(math.log((width / (ab[0] - 1)) / (height / (ab[1] - 1)))))


def _bumps(x, centres, width):
    """x: (..., 1), centres: (k,) -> (..., k) Gaussian bump values."""
    return np.exp(-0.5 * ((x - centres) / width) ** 2)


def make_wind_grid(wind_dim: int, lower, upper, max_thrust: float, width: float) -> WindGrid:
    """The grid for a wind_dim-parameter field spanning the box [lower, upper] (m), bump width m."""
    (x0, y0), (x1, y1) = lower, upper
    nx, ny = grid_shape(wind_dim, x1 - x0, y1 - y0)
    xs, ys = np.linspace(x0, x1, nx), np.linspace(y0, y1, ny)
    # prior variance of one component at the box centre: sum_a gx_a^2 * sum_b gy_b^2
    var = (np.sum(_bumps((x0 + x1) / 2, xs, width) ** 2)
           * np.sum(_bumps((y0 + y1) / 2, ys, width) ** 2))
    h, margin = width / LATTICE_PER_WIDTH, LATTICE_MARGIN * width
    lx = np.arange(x0 - margin, x1 + margin + h / 2, h)
    ly = np.arange(y0 - margin, y1 + margin + h / 2, h)
    f32 = lambda a: np.asarray(a, np.float32)
    return WindGrid(f32(xs), f32(ys), float(width), float(max_thrust / np.sqrt(var)),
                    f32([lx[0], ly[0]]), float(h),
                    f32(_bumps(lx[:, None], xs, width)), f32(_bumps(ly[:, None], ys, width)))


def wind_force(grid: WindGrid, weights, positions):
    """Exact field. weights: (2, nx, ny) bump amplitudes, positions: (..., 2) m -> (..., 2) N."""
    gx = jnp.exp(-0.5 * ((positions[..., 0:1] - grid.x_centres) / grid.width) ** 2)  # (..., nx)
    gy = jnp.exp(-0.5 * ((positions[..., 1:2] - grid.y_centres) / grid.width) ** 2)  # (..., ny)
    return grid.scale * jnp.einsum("...a,kab,...b->...k", gx, weights, gy)


def wind_table(grid: WindGrid, weights):
    """weights: (2, nx, ny) -> table: (2, Lx, Ly) N, the field at every lattice node."""
    return grid.scale * jnp.einsum("ia,kab,jb->kij", grid.x_basis, weights, grid.y_basis)


def wind_lookup(grid: WindGrid, table, positions):
    """Bilinear interpolation of table: (2, Lx, Ly) at positions: (n, 2) m -> (n, 2) N.

    Beyond the lattice the edge value holds (it is ~1 % of the field there)."""
    u = (positions - grid.origin) / grid.spacing                       # (n, 2) lattice coords
    size = jnp.asarray(table.shape[1:])
    cell = jnp.clip(jnp.floor(u), 0, size - 2).astype(jnp.int32)
    f = jnp.clip(u - cell, 0.0, 1.0)
    i, j, fx, fy = cell[:, 0], cell[:, 1], f[:, 0], f[:, 1]
    value = ((1 - fx) * (1 - fy) * table[:, i, j] + fx * (1 - fy) * table[:, i + 1, j]
             + (1 - fx) * fy * table[:, i, j + 1] + fx * fy * table[:, i + 1, j + 1])
    return value.T
