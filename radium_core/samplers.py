"""One Langevin-family kernel over a population of chains: MALA, RMH, ULA, gradient ascent (GD).

RADIUM swaps sub-solvers by flags (paper Sec. Approach), so one kernel with
`use_gradients` / `use_mh` / `stochastic` covers R_1, R_0, ULA, GD_a/GD_r and the quench rounds.

Usage (blackjax style: pure functions, the caller jits the whole loop):
    state = init(position, logdensity_fn, grad_clip, scale=scale)   # position: (chains, dim)
    kernel = build_kernel(use_gradients=True, use_mh=True, grad_clip=grad_clip)
    state, info = kernel(keys, state, logdensity_fn, step_size, stochastic, scale)   # keys: (chains, 2)

`step_size` is a scalar or one per chain `(chains,)`. `scale: (dim,)` is a fixed diagonal
preconditioner: the proposal is N(x + step * s^2 * g, 2 step diag(s^2)), so one step size fits
coordinates of very different magnitudes; `scale=None` (or ones) is the plain kernel.

`logdensity_fn` maps `(chains, dim) -> (chains,)` and must be separable across chains (see
`radium_core.logdensity`). Modes: MALA = grad + MH + stochastic; RMH = no grad + MH; ULA = grad,
no MH; GD = stochastic False (always accepts: x <- x + step * g); neither = static.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
from jax.scipy.special import log_ndtr

from radium_core.logdensity import PopulationLogdensity, value_and_grad_per_chain

Array = jax.Array


class SamplerState(NamedTuple):
    """A population of chains; `logdensity_grad` is stored already cleaned and clipped."""

    position: Array  # (chains, dim)
    logdensity: Array  # (chains,)
    logdensity_grad: Array  # (chains, dim)


class StepInfo(NamedTuple):
    """Per-chain diagnostics of one kernel step (the REINFORCE kernel returns the same type)."""

    acceptance_rate: Array  # (chains,) probability of accepting this step's proposal
    is_accepted: Array  # (chains,) bool
    is_nan: Array  # (chains,) bool: the proposal's log-density or gradient was non-finite
    grad_norm: Array  # (chains,) norm of the stored (clipped) gradient after the step
    # (chains,) min(1, Metropolis-Hastings ratio) of this proposal, also where the kernel does not
    # apply it (ULA, GD): the statistic that step-size adaptation steers toward its target
    metropolis_probability: Array


def chain_noise(keys: Array, dim: int) -> tuple[Array, Array]:
    """Each chain's standard-normal draw `xi: (chains, dim)` and log-uniform `(chains,)` for MH.

    One N(0, I_{dim+1}) draw per chain key (vmapped, so a chain's draw never depends on the other
    chains in the batch); the extra coordinate z gives log U = log Phi(z), U ~ Uniform(0, 1).
    One PRNG call per step keeps XLA compile times low (each threefry instance costs ~0.3 s on CPU).
    """
    draws = jax.vmap(lambda key: jax.random.normal(key, (dim + 1,)))(keys)
    return draws[:, :dim], log_ndtr(draws[:, dim])


def clip_to_norm(grad: Array, max_norm: Array) -> Array:
    """Rescale each row of `grad: (chains, dim)` whose L2 norm exceeds `max_norm: (chains,)` to that norm.

    The threshold is relative to the noise norm (about sqrt(dim)), as in the research code.
    """
    norm = jnp.linalg.norm(grad, axis=-1)
    factor = jnp.where(norm > max_norm, max_norm / jnp.where(norm > 0, norm, 1.0), 1.0)
    return grad * factor[:, None]


def _evaluate(logdensity_fn: PopulationLogdensity, position: Array, use_gradients: bool) -> tuple[Array, Array]:
    """Values `(c,)` and gradients `(c, d)`; gradient-free modes skip the reverse pass (zeros)."""
    if use_gradients:
        return value_and_grad_per_chain(logdensity_fn)(position)
    return logdensity_fn(position), jnp.zeros_like(position)


def init(position: Array, logdensity_fn: PopulationLogdensity, grad_clip: float = jnp.inf,
         use_gradients: bool = True, scale: Array | None = None) -> SamplerState:
    """Start chains at `position: (c, d)`: evaluate log-density and gradient, clean and clip them.

    The stored gradient is the preconditioned one, `scale * grad` (`scale: (d,)`, None: ones).
    The init clip threshold is grad_clip * sqrt(d), the expected norm of a N(0, I_d) draw (the step
    uses the actual draw's norm). Non-finite gradient entries become 0 and a non-finite log-density
    becomes -inf, so the state never holds NaN and any finite proposal is accepted from there.
    """
    position = jnp.asarray(position)
    logdensity, grad = _evaluate(logdensity_fn, position, use_gradients)
    grad = jnp.where(jnp.isfinite(grad), grad, 0.0)
    if scale is not None:
        grad = scale * grad
    threshold = jnp.full(position.shape[:1], grad_clip * jnp.sqrt(position.shape[-1]), dtype=position.dtype)
    grad = clip_to_norm(grad, threshold)
    logdensity = jnp.where(jnp.isfinite(logdensity), logdensity, -jnp.inf)
    return SamplerState(position, logdensity, grad)


def _log_transition(to: Array, start: Array, start_grad: Array, step_size, scale) -> Array:
    """log q(to | start) up to a constant, for the preconditioned Langevin proposal
    N(start + step * s * g~, 2 step diag(s^2)), where g~ = s * g is the stored gradient."""
    residual = (to - start - step_size * (scale * start_grad)) / scale
    return -jnp.sum(residual**2, axis=-1) / (4.0 * step_size[:, 0])


def _langevin_proposal(state: SamplerState, logdensity_fn: PopulationLogdensity, xi: Array, step_size,
                       stochastic, scale: Array | None, use_gradients: bool,
                       grad_clip) -> tuple[Array, Array, Array, Array]:
    """The preconditioned Langevin proposal from `state` with noise `xi: (chains, dim)` (none
    where `stochastic` is false): `(proposal, its log-density, its cleaned and clipped gradient,
    log MH ratio)`; a NaN ratio becomes -inf."""
    position = state.position
    dim = position.shape[-1]
    scale = jnp.ones((dim,), position.dtype) if scale is None else jnp.asarray(scale, position.dtype)
    step = jnp.broadcast_to(jnp.asarray(step_size, position.dtype), position.shape[:1])[:, None]
    grad = state.logdensity_grad if use_gradients else jnp.zeros_like(position)
    noise_scale = jnp.where(stochastic, jnp.sqrt(2.0 * step), 0.0)
    proposal = position + step * (scale * grad) + noise_scale * (scale * xi)

    new_logdensity, new_grad = _evaluate(logdensity_fn, proposal, use_gradients)
    # a non-finite log-density rules the proposal out; non-finite gradient entries become 0
    # (rejecting those points too would give them zero weight)
    new_grad = scale * jnp.where(jnp.isfinite(new_grad), new_grad, 0.0)
    new_grad = clip_to_norm(new_grad, jnp.linalg.norm(xi, axis=-1) * grad_clip)

    # the Langevin kernel's ratio; for RMH (no gradients) the transition terms cancel
    log_alpha = (new_logdensity - state.logdensity
                 + _log_transition(position, proposal, new_grad, step, scale)
                 - _log_transition(proposal, position, grad, step, scale))
    return proposal, new_logdensity, new_grad, jnp.where(jnp.isnan(log_alpha), -jnp.inf, log_alpha)


def langevin_probability(keys: Array, state: SamplerState, logdensity_fn: PopulationLogdensity,
                         step_size, scale: Array | None = None, grad_clip=jnp.inf) -> Array:
    """`(chains,)` min(1, MH ratio) of a MALA proposal from `state`, with the noise of `keys`.

    What a noise-free move's step adapts on: on a Gaussian the gradient-ascent move itself is
    accepted with probability 1 wherever it is stable, so steering its own rate to a target
    below 1 would push the step past stability; MALA's rate keeps it where MALA's would be.
    """
    xi, _ = chain_noise(keys, state.position.shape[-1])
    _, new_logdensity, _, log_alpha = _langevin_proposal(state, logdensity_fn, xi, step_size, True,
                                                         scale, True, grad_clip)
    return jnp.where(jnp.isfinite(new_logdensity), jnp.exp(jnp.minimum(log_alpha, 0.0)), 0.0)


def build_kernel(use_gradients: bool, use_mh: bool, grad_clip: float = jnp.inf) -> Callable:
    """Build `kernel(keys, state, logdensity_fn, step_size, stochastic, scale) -> (SamplerState, StepInfo)`.

    `use_gradients`, `use_mh` and `grad_clip` are static; `step_size` (scalar or `(chains,)`),
    `stochastic` and `scale` (`(dim,)`, None: ones) may be traced. The clip applies to the
    preconditioned gradient, relative to the norm of the (whitened) noise draw.
    """

    def kernel(keys: Array, state: SamplerState, logdensity_fn: PopulationLogdensity,
               step_size, stochastic=True, scale: Array | None = None) -> tuple[SamplerState, StepInfo]:
        xi, log_uniform = chain_noise(keys, state.position.shape[-1])
        proposal, new_logdensity, new_grad, log_alpha = _langevin_proposal(
            state, logdensity_fn, xi, step_size, stochastic, scale, use_gradients, grad_clip)
        is_nan = ~jnp.isfinite(new_logdensity)
        metropolis_probability = jnp.where(is_nan, 0.0, jnp.exp(jnp.minimum(log_alpha, 0.0)))
        if use_mh:
            mh_accept = jnp.where(stochastic, log_uniform < log_alpha, True)
            acceptance_rate = jnp.where(stochastic, jnp.exp(jnp.minimum(log_alpha, 0.0)), 1.0)
        else:
            mh_accept = jnp.ones_like(is_nan)
            acceptance_rate = jnp.ones_like(new_logdensity)
        is_accepted = mh_accept & ~is_nan
        acceptance_rate = jnp.where(is_nan, 0.0, acceptance_rate)

        keep = is_accepted[:, None]
        new_state = SamplerState(
            position=jnp.where(keep, proposal, state.position),
            logdensity=jnp.where(is_accepted, new_logdensity, state.logdensity),
            logdensity_grad=jnp.where(keep, new_grad, state.logdensity_grad),
        )
        info = StepInfo(acceptance_rate, is_accepted, is_nan,
                        jnp.linalg.norm(new_state.logdensity_grad, axis=-1), metropolis_probability)
        return new_state, info

    return kernel
