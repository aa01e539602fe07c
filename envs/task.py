"""The one small interface every task implements: priors, a differentiable cost and a simulator.

theta (policy / design) and phi (environment / failure) are flat float32 vectors at this
boundary; `Block`s name their slices for humans, exports and Parquet schemas.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable, Mapping

import jax
import jax.numpy as jnp

Array = jax.Array


@dataclass(frozen=True)
class Block:
    """A named slice `[start, start + size)` of a flat parameter vector."""

    name: str
    start: int
    size: int
    unit: str = ""
    description: str = ""

    @property
    def stop(self) -> int:
        return self.start + self.size


def blocks_from_sizes(spec: list[tuple[str, int, str, str]]) -> tuple[Block, ...]:
    """Lay out consecutive blocks from (name, size, unit, description) tuples."""
    out, start = [], 0
    for name, size, unit, description in spec:
        out.append(Block(name, start, size, unit, description))
        start += size
    return tuple(out)


@dataclass(frozen=True)
class Task:
    """A pure, differentiable simulator with priors.

    Functions act on one (theta, phi) pair unless named `_batch`; all are jit- and vmap-able.
      init_theta(key, n) -> (n, theta_dim)      initial policies (the repair chains' start)
      sample_phi(key, n) -> (n, phi_dim)        i.i.d. draws from the environment prior
      theta_logprior(theta) -> ()               log p_theta0 (up to a constant)
      phi_logprior(phi) -> ()                   log p_phi0 (up to a constant)
      cost(theta, phi) -> ()                    J(theta, phi); J > failure_level is a failure
      cost_batch(theta: (B, dt), phi: (B, dp)) -> (B,)   J on B pairs; defaults to vmap(cost),
                                                a task may supply a faster batched kernel
      cost_grid(thetas: (a, dt), phis: (b, dp)) -> (a, b)   J on every pair, what the samplers'
                                                log-densities need; None: one cost_batch call on
                                                the a*b pairs; `per_policy_cost_grid` for network
                                                policies where it measured faster (see there)
      policy_batch(theta: (dt,), phis: (B, dp)) -> (B,)   J of one policy on B environments (the
                                                test-set evaluation); None: cost_batch with theta
                                                broadcast; `shared_policy_batch` for networks
      simulate(theta, phi) -> mapping           the full outcome, for inspection and export
      theta_center: (theta_dim,) or None        a trained policy's weights that the repair should
                                                stay near (network policies); theta_blocks are then
                                                its layers. None: theta's prior is the task's own
    """

    name: str
    theta_dim: int
    phi_dim: int
    failure_level: float
    theta_blocks: tuple[Block, ...]
    phi_blocks: tuple[Block, ...]
    init_theta: Callable[[Array, int], Array]
    sample_phi: Callable[[Array, int], Array]
    theta_logprior: Callable[[Array], Array]
    phi_logprior: Callable[[Array], Array]
    cost: Callable[[Array, Array], Array]
    simulate: Callable[[Array, Array], Mapping[str, Any]]
    cost_batch: Callable[[Array, Array], Array] | None = None
    cost_grid: Callable[[Array, Array], Array] | None = None
    policy_batch: Callable[[Array, Array], Array] | None = None
    theta_center: Array | None = None
    description: str = ""
    metadata: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self):
        for label, blocks, dim in (("theta", self.theta_blocks, self.theta_dim),
                                   ("phi", self.phi_blocks, self.phi_dim)):
            if sum(b.size for b in blocks) != dim or (blocks and blocks[-1].stop != dim):
                raise ValueError(f"{self.name}: {label}_blocks do not tile {label}_dim={dim}")
        if self.cost_batch is None:
            object.__setattr__(self, "cost_batch", jax.vmap(self.cost))

    def policy_costs(self, theta: Array, phis: Array) -> Array:
        """J of one policy theta (dt,) on environments phis (B, dp) -> (B,)."""
        if self.policy_batch is not None:
            return self.policy_batch(theta, phis)
        return self.cost_batch(jnp.broadcast_to(theta, (phis.shape[0], theta.shape[-1])), phis)

    def split_theta(self, theta) -> dict[str, Any]:
        """Named blocks of one theta (or of a batch, along the last axis)."""
        return {b.name: theta[..., b.start:b.stop] for b in self.theta_blocks}

    def split_phi(self, phi) -> dict[str, Any]:
        return {b.name: phi[..., b.start:b.stop] for b in self.phi_blocks}


def shared_policy_batch(cost: Callable[[Array, Array], Array]) -> Callable[[Array, Array], Array]:
    """policy_batch(theta: (dt,), phis: (B, dp)) -> (B,): vmap over the environments with the
    policy's weights shared (in_axes None), not copied per example.

    Why: vmapped with a copy of the weights per example, every convolution of a network policy
    becomes a per-example (grouped) one, which XLA:CPU runs several times slower than one
    convolution on a batch of images (test-set evaluation per rollout, one core: grasp
    0.20-0.38x, highway 0.66x; benchmarks/results/cost_grid_*.json)."""
    return jax.vmap(cost, in_axes=(None, 0))


def per_policy_cost_grid(cost: Callable[[Array, Array], Array]) -> Callable[[Array, Array], Array]:
    """cost_grid(thetas: (a, dt), phis: (b, dp)) -> (a, b): a lax.map over the policies, each a
    `shared_policy_batch` over the environments.

    Why: the same grouped convolutions, in the samplers' grids. It pays where the forward
    convolutions dominate the gradient: grasp's repair and failure grids per rollout 0.21-0.29x.
    Not for highway, whose gradient (patch-matrix convolution reverse passes in a 60-step scan)
    ran 1.05-1.67x slower this way
    (benchmarks/results/cost_grid_grasp_box_grasp_mug_highway_car.json)."""
    batch = shared_policy_batch(cost)

    def cost_grid(thetas: Array, phis: Array) -> Array:
        return jax.lax.map(lambda theta: batch(theta, phis), thetas)

    return cost_grid


def as_float(x) -> Array:
    return jnp.asarray(x, dtype=jnp.float32)
