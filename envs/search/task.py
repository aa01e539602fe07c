"""Search tasks (3v5 Robotarium, 6v10, 12v20) as `envs.task.Task`s: seekers vs hiders in an arena.

Why: the RADIUM search benchmark. theta = seekers' Bézier control points, phi = hiders'; both
flat, agent-major (agent, point, xy), metres, arena centred at (0, 0). J: see envs.search.game.
Research code facts kept: 5 control points, 10 s at dt 0.1 (100 steps), sensing radius 0.5 m,
b = 100, max speed (w + h) / 10 s, prior sharpness 20 on the full arena, p0 free, starts 0.2 m
inside the left (seekers) / right (hiders) edge, J* = 0.0 (run scripts; the paper's table and
the script default say -0.1). Our choices (the research code is silent or differs):
  * phi holds the hiders only (the paper's dims; the research code's unused "disturbance" is
    dropped), so 3v5 is 30 / 50, 6v10 60 / 100, 12v20 120 / 200;
  * each agent starts at its own (soft-clipped) curve start, not at a fixed start position;
  * soft clip = lo + softplus(10 (x - lo)) / 10 - softplus(10 (x - hi)) / 10 (formula unknown);
  * 6v10 arena 4.0 x 6.4 m: the 12v20 width and seeker density at half its 12.8 m height;
  * init_theta and sample_phi draw like the research code: p0 at the agent's start position,
    the other points uniform in the arena (the prior density is the soft box on all points).
"""

from __future__ import annotations

import jax.numpy as jnp

from envs import priors
from envs.search.game import (SearchGame, agent_paths, hider_margins, search_cost,
                              separations)
from envs.smooth import softmax
from envs.task import Task, blocks_from_sizes

PRIOR_SHARPNESS = 20.0
ARENAS = {  # name: (seekers, hiders, width m, height m)
    "search3v5": (3, 5, 3.2, 2.0),
    "search6v10": (6, 10, 4.0, 6.4),
    "search12v20": (12, 20, 4.0, 12.8),
}


def _sample_paths(game: SearchGame, starts, key, n: int):
    """(n, agents * points * 2): p0 at each agent's start, the other points uniform in the arena."""
    agents, points = starts.shape[0], game.n_points
    free = priors.uniform_sample(key, n * agents * (points - 1), game.lower, game.upper)
    free = free.reshape(n, agents, points - 1, 2)
    first = jnp.broadcast_to(jnp.asarray(starts)[None, :, None, :], (n, agents, 1, 2))
    return jnp.concatenate([first, free], axis=2).reshape(n, -1)


def make_search_task(name: str, failure_level: float = 0.0, **game_overrides) -> Task:
    """The task `name` in ARENAS; `game_overrides` replace SearchGame constants (e.g. n_points)."""
    if name not in ARENAS:
        raise ValueError(f"unknown search task {name!r}; known: {', '.join(ARENAS)}")
    ns, nh, width, height = ARENAS[name]
    game = SearchGame(n_seekers=ns, n_hiders=nh, width=width, height=height, **game_overrides)
    p = game.n_points
    shape_s, shape_h = (ns, p, 2), (nh, p, 2)
    seeker_starts, hider_starts = game.starts(ns, -1.0), game.starts(nh, +1.0)
    layout = f"control points p_0..p_{p - 1} as [x0, y0, x1, y1, ...]"
    theta_blocks = blocks_from_sizes(
        [(f"seeker_{i}", 2 * p, "m", f"seeker {i}: {layout}") for i in range(ns)])
    phi_blocks = blocks_from_sizes(
        [(f"hider_{i}", 2 * p, "m", f"hider {i}: {layout}") for i in range(nh)])
    lo, hi = jnp.asarray(game.lower), jnp.asarray(game.upper)

    def logprior(x):
        return priors.smoothed_uniform_logpdf(x.reshape(-1, 2), lo, hi, PRIOR_SHARPNESS)

    def cost(theta, phi):
        return search_cost(game, theta.reshape(shape_s), phi.reshape(shape_h))

    def simulate(theta, phi):
        """Trajectories (time axis first, m) and per-hider detection of one game."""
        seekers, seeker_curves = agent_paths(game, theta.reshape(shape_s))
        hiders, hider_curves = agent_paths(game, phi.reshape(shape_h))
        dist = separations(game, seekers, hiders)                  # (T, nh, ns)
        margins = hider_margins(game, dist)
        per_hider = jnp.swapaxes(dist, 0, 1).reshape(nh, -1)       # (nh, T * ns)
        closest = jnp.argmin(per_hider, axis=1)
        min_distance = jnp.min(per_hider, axis=1)
        return {
            "time": jnp.asarray(game.times()),
            "seeker_positions": seekers, "hider_positions": hiders,  # (T, agents, 2)
            "seeker_targets": seeker_curves, "hider_targets": hider_curves,
            "hider_margin": margins,               # (nh,) soft min distance - radius, m
            "hider_min_distance": min_distance,    # (nh,) exact closest approach, m
            "hider_closest_seeker": closest % ns,  # (nh,)
            "hider_closest_time": jnp.asarray(game.times())[closest // ns],  # (nh,) s
            "hider_detected": min_distance <= game.sensing_radius,          # (nh,)
            "escaped": jnp.sum(min_distance > game.sensing_radius),
            "cost": softmax(margins, game.sharpness),
        }

    return Task(
        name=name, theta_dim=ns * p * 2, phi_dim=nh * p * 2, failure_level=failure_level,
        theta_blocks=theta_blocks, phi_blocks=phi_blocks,
        init_theta=lambda key, n: _sample_paths(game, seeker_starts, key, n),
        sample_phi=lambda key, n: _sample_paths(game, hider_starts, key, n),
        theta_logprior=logprior, phi_logprior=logprior, cost=cost, simulate=simulate,
        description=(f"Search: {ns} seekers vs {nh} hiders in a {width} x {height} m arena; "
                     "theta / phi = Bézier control points of seeker / hider paths; J > 0 when "
                     "some hider never comes within the 0.5 m sensing radius."),
        metadata={
            "n_seekers": ns, "n_hiders": nh, "arena_width_m": width, "arena_height_m": height,
            "arena_lower_m": game.lower.tolist(), "arena_upper_m": game.upper.tolist(),
            "control_points": p, "layout": "flat (agent, point, xy), row-major",
            "duration_s": game.duration, "dt_s": game.dt, "steps": game.steps,
            "sensing_radius_m": game.sensing_radius, "max_speed_mps": game.max_speed,
            "sharpness": game.sharpness, "clip_sharpness": game.clip_sharpness,
            "prior_sharpness": PRIOR_SHARPNESS,
            "seeker_starts_m": seeker_starts.tolist(), "hider_starts_m": hider_starts.tolist(),
            "units": "m, s",
        },
    )
