"""The formation rollout (PD-tracked double integrators in wind) and its cost terms, pure JAX.

Why: the formation benchmark's J = connectivity (softmax over time of 1 / (lambda_2 + 0.01))
+ goal (10 sqrt(mean((COM_T - goal)^2) + 0.01)) + collision (0.1 / (softplus(b m) / b), m the
softmin of all pair distances over time).
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from envs.arena import ArenaMixin
from envs.bezier import bezier
from envs.dynamics import double_integrator
from envs.formation.connectivity import fiedler_value, link_weights, pair_index
from envs.formation.wind import WindGrid, wind_lookup, wind_table
from envs.smooth import softmax, softmin


@dataclass(frozen=True)
class Swarm(ArenaMixin):
    """Drone count and the research code's constants (SI units); the arena is centred at 0."""

    n: int
    n_points: int = 3            # Bézier control points per drone
    width: float = 3.2           # m
    height: float = 3.0          # m
    comm_range: float = 0.5      # R, m
    mass: float = 0.2            # kg
    kp: float = 10.0             # N/m, PD gain on position error
    kd: float = 5.0              # N s/m, PD gain on velocity
    dt: float = 0.05             # s
    duration: float = 30.0       # s
    sharpness: float = 20.0      # connectivity softmax b over time (research code)
    collision_sharpness: float = 100.0  # collision softmin b over time and pairs (research: 20)
    connectivity_every: int = 1  # lambda_2 on every k-th state (1: all, the research code)

    def starts(self) -> np.ndarray:
        """(n, 2) at rest on the line x = -w/2 + R, y = linspace(-h/2 + R, h/2 - R, n)."""
        r = self.comm_range
        y = np.linspace(-self.height / 2 + r, self.height / 2 - r, self.n)
        return np.stack([np.full(self.n, -self.width / 2 + r), y], -1).astype(np.float32)

    def goal(self) -> np.ndarray:
        """(2,) the goal of the centre of mass, [w/2 - R, 0]."""
        return np.array([self.width / 2 - self.comm_range, 0.0], np.float32)


def fly(swarm: Swarm, grid: WindGrid, control, wind_weights):
    """control: (n, points, 2), wind_weights: (2, nx, ny) -> positions, velocities, targets,
    each (steps + 1, n, 2): u = -kp (p - target) - kd v, m dv/dt = u + wind(p) (tabulated)."""
    t = jnp.asarray(swarm.times() / swarm.duration)
    targets = jnp.swapaxes(bezier(control, t), 0, 1)     # (steps + 1, n, 2)

    table = wind_table(grid, wind_weights)              # (2, Lx, Ly) N, once per flight

    def accel(p, v, target):
        u = -swarm.kp * (p - target) - swarm.kd * v
        return (u + wind_lookup(grid, table, p)) / swarm.mass

    p0 = jnp.asarray(swarm.starts())
    positions, velocities = double_integrator(p0, jnp.zeros_like(p0), accel, targets[:-1], swarm.dt)
    return positions, velocities, targets


def pair_distances(swarm: Swarm, positions):
    """positions: (T, n, 2) -> (T, n (n - 1) / 2) distances, i < j, sqrt(|.|^2 + 1e-3) m."""
    i, j = pair_index(swarm.n)
    x, y = positions[..., 0], positions[..., 1]     # by component: see envs.smooth.square_sum
    return jnp.sqrt((x[:, i] - x[:, j]) ** 2 + (y[:, i] - y[:, j]) ** 2 + 1e-3)


def cost_terms(swarm: Swarm, positions, link_logits):
    """positions: (T, n, 2), link_logits: (n, n) -> dict of the cost terms and lambda_2: (T_c,)."""
    lam2 = fiedler_value(link_weights(positions[::swarm.connectivity_every], link_logits,
                                      swarm.comm_range))
    b = swarm.sharpness
    connectivity = softmax(1.0 / (lam2 + 1e-2), b)
    com_error = jnp.mean(positions[-1], axis=0) - jnp.asarray(swarm.goal())
    goal = 10.0 * jnp.sqrt(jnp.mean(com_error ** 2) + 1e-2)
    bc = swarm.collision_sharpness
    closest = softmin(pair_distances(swarm, positions), bc)
    collision = 0.1 / (jax.nn.softplus(bc * closest) / bc)
    return {"connectivity": connectivity, "goal": goal, "collision": collision,
            "lambda2": lam2, "soft_min_separation": closest}


def formation_cost(swarm: Swarm, grid: WindGrid, control, wind_weights, link_logits):
    """J: the sum of connectivity, goal and collision terms of one flight."""
    positions, _, _ = fly(swarm, grid, control, wind_weights)
    terms = cost_terms(swarm, positions, link_logits)
    return terms["connectivity"] + terms["goal"] + terms["collision"]
