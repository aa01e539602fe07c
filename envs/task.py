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
      simulate(theta, phi) -> mapping           the full outcome, for inspection and export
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
    description: str = ""
    metadata: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self):
        for label, blocks, dim in (("theta", self.theta_blocks, self.theta_dim),
                                   ("phi", self.phi_blocks, self.phi_dim)):
            if sum(b.size for b in blocks) != dim or (blocks and blocks[-1].stop != dim):
                raise ValueError(f"{self.name}: {label}_blocks do not tile {label}_dim={dim}")
        if self.cost_batch is None:
            object.__setattr__(self, "cost_batch", jax.vmap(self.cost))

    def split_theta(self, theta) -> dict[str, Any]:
        """Named blocks of one theta (or of a batch, along the last axis)."""
        return {b.name: theta[..., b.start:b.stop] for b in self.theta_blocks}

    def split_phi(self, phi) -> dict[str, Any]:
        return {b.name: phi[..., b.start:b.stop] for b in self.phi_blocks}


def as_float(x) -> Array:
    return jnp.asarray(x, dtype=jnp.float32)
