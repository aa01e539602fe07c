"""Formation tasks (5 and 10 drones) as `envs.task.Task`s: fly to a goal in wind, stay connected.

Why: the RADIUM formation benchmark. theta = every drone's Bézier control points (agent-major
(drone, point, xy), m); phi = [wind_x, wind_y, link_strength]: a Gaussian-bump wind-force field
(envs.formation.wind, N(0, 1) amplitudes, default 1280 numbers = the paper's phi dim) and one
logit c ~ N(-Phi^-1(0.02), 1) per drone pair (link weight factor sigmoid(4 c); P(c < 0) = 2 %).
Research code facts kept: 3 control points, PD tracking (10, 5), m = 0.2 kg, dt 0.05 s over 30 s,
arena 3.2 x 3.0 m, R = 0.5 m, max wind thrust 1 N, the three cost terms (connectivity b = 20),
J* = 10.
Our choices: the wind field (the research code uses one "half kernel", 4 numbers, and the paper
gives no form); one link logit per unordered pair (the research code symmetrises an n x n
matrix, so its links have std 1/sqrt(2)); the collision softmin over pairs i < j with b = 100
(research: 20, whose log(count)/b bias of 0.5 m makes formation10 fail for every theta).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from scipy.stats import norm

from envs import priors
from envs.formation.connectivity import pair_index, symmetric_from_pairs
from envs.formation.swarm import Swarm, cost_terms, fly, formation_cost, pair_distances
from envs.formation.wind import make_wind_grid, wind_lookup, wind_table
from envs.task import Task, blocks_from_sizes

PRIOR_SHARPNESS = 20.0
LINK_FAILURE_PROBABILITY = 0.02
FAILURE_LEVEL = 10.0


def make_formation_task(n: int, wind_dim: int = 1280, max_wind_thrust: float = 1.0,
                        wind_length: float = 0.5, failure_level: float = FAILURE_LEVEL,
                        **swarm_overrides) -> Task:
    """The task "formation{n}"; wind_dim: the wind field's parameter count (even, see wind.py),
    wind_length: its bump width l (m); `swarm_overrides` replace Swarm constants."""
    swarm = Swarm(n=n, **swarm_overrides)
    starts = swarm.starts()
    if n > 1 and float(abs(starts[1, 1] - starts[0, 1])) > swarm.comm_range + 1e-6:
        raise ValueError(f"{n} drones start more than R = {swarm.comm_range} m apart")
    grid = make_wind_grid(wind_dim, swarm.lower, swarm.upper, max_wind_thrust, wind_length)
    nx, ny = grid.shape
    p, n_pairs = swarm.n_points, n * (n - 1) // 2
    shape = (n, p, 2)
    mu = float(-norm.ppf(LINK_FAILURE_PROBABILITY))
    pi, pj = pair_index(n)
    theta_blocks = blocks_from_sizes(
        [(f"drone_{k}", 2 * p, "m", f"drone {k}: control points p_0..p_{p - 1} as "
          "[x0, y0, x1, y1, ...]") for k in range(n)])
    bump = f"amplitudes of the {nx} x {ny} Gaussian-bump grid, index a * {ny} + b (x index a)"
    phi_blocks = blocks_from_sizes([
        ("wind_x", nx * ny, "1", f"x-force {bump}; N(0, 1) prior: force std {max_wind_thrust} N"),
        ("wind_y", nx * ny, "1", f"y-force {bump}; N(0, 1) prior: force std {max_wind_thrust} N"),
        ("link_strength", n_pairs, "1",
         "logit c per drone pair (i < j, row-major): link weight factor sigmoid(4 c)"),
    ])
    lo, hi = jnp.asarray(swarm.lower), jnp.asarray(swarm.upper)

    def unpack(theta, phi):
        wind = phi[:grid.dim].reshape(2, nx, ny)
        return theta.reshape(shape), wind, symmetric_from_pairs(phi[grid.dim:], n)

    def init_theta(key, count):
        """Straight lines toward the goal: start + N(0, 0.1^2), x offsets linspace(0, w - 2R)."""
        noise = 0.1 * jax.random.normal(key, (count,) + shape, jnp.float32)
        offset = jnp.linspace(0.0, swarm.width - 2 * swarm.comm_range, p)
        line = jnp.asarray(starts)[:, None, :] + jnp.stack([offset, jnp.zeros(p)], -1)[None]
        return (line[None] + noise).reshape(count, -1)

    def sample_phi(key, count):
        kw, kl = jax.random.split(key)
        return jnp.concatenate([priors.gaussian_sample(kw, count, 0.0, 1.0, grid.dim),
                                priors.gaussian_sample(kl, count, mu, 1.0, n_pairs)], axis=1)

    def phi_logprior(phi):
        return (priors.gaussian_logpdf(phi[:grid.dim], 0.0, 1.0)
                + priors.gaussian_logpdf(phi[grid.dim:], mu, 1.0))

    def cost(theta, phi):
        return formation_cost(swarm, grid, *unpack(theta, phi))

    def simulate(theta, phi):
        """States and connectivity over time (time axis first), and the cost terms."""
        control, wind, links = unpack(theta, phi)
        positions, velocities, targets = fly(swarm, grid, control, wind)
        table = wind_table(grid, wind)
        terms = cost_terms(swarm, positions, links)
        dist = pair_distances(swarm, positions)
        return {
            "time": jnp.asarray(swarm.times()),                    # (T,) s
            "positions": positions, "velocities": velocities,      # (T, n, 2) m, m/s
            "targets": targets,                                    # (T, n, 2) m, Bézier points
            "wind_force": jax.vmap(lambda p: wind_lookup(grid, table, p))(positions),  # (T, n, 2) N
            "lambda2": terms["lambda2"],                           # (T_c,) every k-th state
            "lambda2_time": jnp.asarray(swarm.times()[::swarm.connectivity_every]),
            "min_separation": jnp.min(dist, axis=1),               # (T,) m
            "link_weight_factor": jax.nn.sigmoid(4.0 * links),     # (n, n)
            "final_com": jnp.mean(positions[-1], axis=0),           # (2,) m
            "connectivity_cost": terms["connectivity"], "goal_cost": terms["goal"],
            "collision_cost": terms["collision"],
            "cost": terms["connectivity"] + terms["goal"] + terms["collision"],
        }

    return Task(
        name=f"formation{n}", theta_dim=n * p * 2, phi_dim=grid.dim + n_pairs,
        failure_level=failure_level, theta_blocks=theta_blocks, phi_blocks=phi_blocks,
        init_theta=init_theta, sample_phi=sample_phi,
        theta_logprior=lambda th: priors.smoothed_uniform_logpdf(
            th.reshape(-1, 2), lo, hi, PRIOR_SHARPNESS),
        phi_logprior=phi_logprior, cost=cost, simulate=simulate,
        description=(f"Formation: {n} drones (PD-tracked double integrators) fly to a goal "
                     f"through a {wind_dim}-parameter wind field keeping their communication "
                     "graph connected; J = softmax_t 1/(lambda_2 + 0.01) + goal + collision."),
        metadata={
            "n_drones": n, "control_points": p, "layout": "theta flat (drone, point, xy)",
            "arena_lower_m": swarm.lower.tolist(), "arena_upper_m": swarm.upper.tolist(),
            "comm_range_m": swarm.comm_range, "mass_kg": swarm.mass, "kp": swarm.kp,
            "kd": swarm.kd, "dt_s": swarm.dt, "duration_s": swarm.duration,
            "sharpness": swarm.sharpness, "collision_sharpness": swarm.collision_sharpness,
            "steps": swarm.steps, "connectivity_every": swarm.connectivity_every,
            "starts_m": starts.tolist(), "goal_m": swarm.goal().tolist(),
            "wind_dim": grid.dim, "wind_grid": [nx, ny],
            "wind_x_centres_m": grid.x_centres.tolist(),
            "wind_y_centres_m": grid.y_centres.tolist(),
            "wind_bump_width_m": grid.width, "wind_scale_n": grid.scale,
            "max_wind_thrust_n": max_wind_thrust, "link_prior_mean": mu,
            "link_pairs": [[int(a), int(b)] for a, b in zip(pi, pj)],
            "prior_sharpness": PRIOR_SHARPNESS, "units": "m, s, kg, N",
        },
    )
