"""The hide-and-seek rollout and its smooth detection cost, as pure JAX functions on one game.

Why: the search benchmark's J; hiders must come within the seekers' sensing radius at some
time. J = softmax_b over hiders of (softmin_b over time and seekers of distance - radius).
"""

from __future__ import annotations

from dataclasses import dataclass

import jax.numpy as jnp
import numpy as np

from envs.arena import ArenaMixin
from envs.bezier import bezier
from envs.dynamics import cap_speed, single_integrator
from envs.smooth import pairwise_square_distance, softclip, softmax, softmin


@dataclass(frozen=True)
class SearchGame(ArenaMixin):
    """Arena (centred at 0), agent counts and the research code's game constants (SI units)."""

    n_seekers: int
    n_hiders: int
    width: float                 # x extent, m
    height: float                # y extent, m
    n_points: int = 5            # Bézier control points per agent
    duration: float = 10.0       # s
    dt: float = 0.1              # s
    sensing_radius: float = 0.5  # m
    sharpness: float = 100.0     # softmin / softmax b, 1/m
    clip_sharpness: float = 10.0  # soft clip of targets into the arena, 1/m
    start_buffer: float = 0.2    # start positions sit this far inside the arena, m
    distance_eps: float = 1e-4   # m^2, safe-norm floor of distances

    @property
    def max_speed(self) -> float:
        """(width + height) / duration, m/s, for seekers and hiders alike (research code)."""
        return (self.width + self.height) / self.duration

    def starts(self, n: int, side: float) -> np.ndarray:
        """(n, 2) start positions on the left (side=-1) or right (side=+1) edge, spread in y."""
        b, h = self.start_buffer, self.height
        y = np.linspace(-h / 2 + b, h / 2 - b, n) if n > 1 else np.zeros(1)
        x = np.full(n, side * (self.width / 2 - b))
        return np.stack([x, y], -1).astype(np.float32)


def agent_paths(game: SearchGame, control):
    """control: (agents, points, 2) -> (positions, curves), each (steps + 1, agents, 2), m.

    Each agent starts on its curve's (soft-clipped) first point and each step moves toward the
    soft-clipped curve point at the current time, v = target - position capped at max speed."""
    t = jnp.asarray(game.times() / game.duration)
    curves = softclip(bezier(control, t), game.lower, game.upper, game.clip_sharpness)
    curves = jnp.swapaxes(curves, 0, 1)                     # (steps + 1, agents, 2)
    velocity = lambda x, target: cap_speed(target - x, game.max_speed)
    positions = single_integrator(curves[0], velocity, curves[:-1], game.dt)
    return positions, curves


def separations(game: SearchGame, seekers, hiders):
    """seekers: (T, ns, 2), hiders: (T, nh, 2) -> distances: (T, nh, ns), m (safe norm)."""
    return jnp.sqrt(pairwise_square_distance(hiders, seekers) + game.distance_eps)


def hider_margins(game: SearchGame, distances):
    """distances: (T, nh, ns) -> (nh,) softmin over time and seekers, minus the sensing radius.

    One logsumexp over both axes equals softmin over seekers then over time; < 0: detected."""
    return softmin(jnp.swapaxes(distances, 0, 1), game.sharpness, axis=(1, 2)) - game.sensing_radius


def search_cost(game: SearchGame, seeker_control, hider_control):
    """J for seeker_control: (ns, points, 2), hider_control: (nh, points, 2); J > 0: an escape."""
    seekers, _ = agent_paths(game, seeker_control)
    hiders, _ = agent_paths(game, hider_control)
    margins = hider_margins(game, separations(game, seekers, hiders))
    return softmax(margins, game.sharpness)
