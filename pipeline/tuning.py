"""How a run's kernels are tuned: preconditioners, the repair prior, and step sizes that adapt.

The coordinator and both executors build kernels from the same `KernelOptions`, and every array
here is a deterministic function of the task, so a chain computes the same on any worker.
"""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass
from typing import Any

import numpy as np

from pipeline.config import ConfigError
from radium_core import adaptation
from radium_core.logdensity import make_gaussian_logprior
from radium_core.methods import Method
from radium_core.preconditioning import block_scale
from radium_core.rounds import ChainTuning, fixed_tuning

RANDOM_WALK_TARGET = 0.23  # optimal acceptance of random-walk Metropolis in many dimensions
LANGEVIN_TARGET = 0.57  # optimal acceptance of MALA in many dimensions
SCALE_DRAWS = 256  # prior draws that estimate a block's spread
SCALE_KEY = 20_240_601  # fixed, so every process derives the same preconditioner


@dataclass(frozen=True)
class KernelOptions:
    """What a population's kernel is built with beyond its numbers (hashable: a cache key)."""

    preconditioner: str = "none"  # "none" | "block"
    theta_prior: str = "task"  # repair only: "task" | "gaussian"


def resolve_theta_prior(task, kind: str) -> str:
    """"auto" -> "gaussian" where the task has a trained policy to stay near, else "task"."""
    if kind == "auto":
        return "gaussian" if task.theta_center is not None else "task"
    if kind == "gaussian" and task.theta_center is None:
        raise ConfigError(f"theta_prior.kind=gaussian needs a task with a trained policy "
                          f"(theta_center); {task.name} has none: use task or auto")
    return kind


def kernel_options(config, task) -> dict[str, KernelOptions]:
    """Each population's KernelOptions from the run's config."""
    theta_prior = resolve_theta_prior(task, config.theta_prior.kind)
    return {"repair": KernelOptions(config.repair.preconditioner, theta_prior),
            "predict": KernelOptions(config.predict.preconditioner, "task")}


def prior_weight(config, options: KernelOptions, weight: float) -> float:
    """The repair prior's weight: w / relative_scale^2 for the Gaussian prior (so its per-weight
    standard deviation is relative_scale times its layer's RMS), else w."""
    if options.theta_prior == "gaussian":
        return weight / config.theta_prior.relative_scale ** 2
    return weight


def layer_scale(task) -> np.ndarray:
    """`(theta_dim,)`: the RMS of the trained policy's layer that each weight belongs to."""
    sizes = [b.size for b in task.theta_blocks]
    return np.asarray(block_scale(np.asarray(task.theta_center)[None], sizes), np.float32)


def task_for_kernels(task, options: KernelOptions):
    """`task` with the repair prior that `options` names (the task itself for "task")."""
    if options.theta_prior != "gaussian":
        return task
    prior = make_gaussian_logprior(task.theta_center, layer_scale(task))
    return dataclasses.replace(task, theta_logprior=prior)


def population_scale(task, population: str, preconditioner: str) -> np.ndarray:
    """`(dim,)` diagonal preconditioner of a population: ones for "none"; for "block", the
    trained policy's per-layer RMS (repair of a network), else the per-block spread of prior draws."""
    import jax

    blocks = task.theta_blocks if population == "repair" else task.phi_blocks
    dim = task.theta_dim if population == "repair" else task.phi_dim
    if preconditioner == "none":
        return np.ones(dim, np.float32)
    if preconditioner != "block":
        raise ValueError(f"preconditioner must be none or block, got {preconditioner!r}")
    if population == "repair" and task.theta_center is not None:
        return layer_scale(task)
    draw = task.init_theta if population == "repair" else task.sample_phi
    draws = draw(jax.random.PRNGKey(SCALE_KEY), SCALE_DRAWS)
    return np.asarray(block_scale(draws, [b.size for b in blocks]), np.float32)


@functools.lru_cache(maxsize=32)
def cached_population_scale(task_name: str, population: str, preconditioner: str) -> np.ndarray:
    """population_scale of a registered task, computed once per process."""
    from envs import make_task

    return population_scale(make_task(task_name), population, preconditioner)


def target_acceptance(method: Method, configured: float | None) -> float:
    """The acceptance rate step_size auto aims at: the config's, else the kernel's optimum."""
    if configured is not None:
        return float(configured)
    random_walk = method.kernel == "langevin" and not method.use_gradients
    return RANDOM_WALK_TARGET if random_walk else LANGEVIN_TARGET


class StepSizes:
    """Each population's step sizes over a run: fixed, or adapted in the warm-up rounds.

    With step_size auto a population adapts in rounds 1..warmup_rounds, each chain by dual
    averaging; after the last warm-up round every chain takes the geometric mean of the chains'
    averaged steps, and keeps it, so the rounds after warm-up are exact MH chains.
    """

    def __init__(self, config, method: Method):
        self.warmup_rounds = config.adaptation.rounds_for(config.rounds)
        self.chains = config.chains
        self.sections = {"repair": config.repair, "predict": config.predict}
        self.targets = {name: target_acceptance(method, section.target_acceptance)
                        for name, section in self.sections.items()}
        self.updated = [name for name, moves in (("repair", method.repair), ("predict", method.predict))
                        if moves]
        # GD adapts on a MALA proposal, which nothing measures after warm-up (radium_core.rounds)
        self.noise_free = method.moves_without_noise

    def is_auto(self, population: str) -> bool:
        return self.sections[population].step_size == "auto"

    def initial(self, population: str) -> ChainTuning:
        """Round 1's tuning: the initial step (auto) or the fixed step, on every chain."""
        section = self.sections[population]
        start = section.initial_step_size if self.is_auto(population) else section.step_size
        return as_numpy(fixed(np.full(self.chains, start, np.float32)))

    def adapts(self, population: str, round_index: int) -> bool:
        """Whether round `round_index` (1-based) of `population` moves its step sizes."""
        return self.is_auto(population) and round_index <= self.warmup_rounds

    def after_round(self, population: str, round_index: int, tuning: ChainTuning) -> ChainTuning:
        """The tuning the next round starts from: fixed at the pooled step after warm-up ends."""
        if self.is_auto(population) and round_index == self.warmup_rounds:
            return as_numpy(fixed(np.full(self.chains, pooled_step_size(tuning), np.float32)))
        return as_numpy(tuning)

    def summary(self, tunings: dict[str, ChainTuning], history: list[dict] = ()) -> dict[str, Any]:
        """Per population that the method moves: mode, warm-up rounds, target, the step in use
        now, and the mean MH acceptance probability it reached in the rounds after warm-up
        (`history`: the run's per-round figures; all rounds for a fixed step)."""
        out = {}
        for name in self.updated:
            section = self.sections[name]
            step = tunings[name].step_size
            after = self.warmup_rounds if self.is_auto(name) else 0
            measured = not (self.noise_free and self.is_auto(name))
            reached = [row[f"{name}/metropolis_probability"] for row in history
                       if measured and row["round"] > after and f"{name}/metropolis_probability" in row]
            out[name] = {"mode": "auto" if self.is_auto(name) else "fixed",
                         "step_size": float(np.exp(np.mean(np.log(step)))),
                         "step_size_per_chain": [float(v) for v in step],
                         "initial_step_size": (section.initial_step_size if self.is_auto(name)
                                               else section.step_size),
                         "warmup_rounds": self.warmup_rounds if self.is_auto(name) else 0,
                         "target_acceptance": self.targets[name] if self.is_auto(name) else None,
                         "acceptance_after_warmup": float(np.mean(reached)) if reached else None,
                         "adapted_on": (None if not self.is_auto(name) else
                                        "mala_proposal" if self.noise_free else "move"),
                         "preconditioner": section.preconditioner}
        return out


def fixed(step_size: np.ndarray) -> ChainTuning:
    """Tuning that holds `step_size: (chains,)` (and would restart adaptation from it)."""
    return as_numpy(fixed_tuning(np.asarray(step_size, np.float32)))


def pooled_step_size(tuning: ChainTuning) -> float:
    """The geometric mean of the chains' averaged (final) dual-averaging steps."""
    return float(np.exp(np.mean(np.asarray(tuning.dual_averaging.log_step_size_avg, np.float64))))


def as_numpy(tuning: ChainTuning) -> ChainTuning:
    """The same tuning with float32 numpy leaves (what executors send and checkpoints keep)."""
    import jax

    return jax.tree_util.tree_map(lambda a: np.asarray(a, np.float32), tuning)


def slice_chains(tuning: ChainTuning, start: int, stop: int) -> ChainTuning:
    import jax

    return jax.tree_util.tree_map(lambda a: a[start:stop], tuning)


def concatenate_chains(tunings) -> ChainTuning:
    import jax

    return jax.tree_util.tree_map(lambda *a: np.concatenate(a), *tunings)


def tuning_to_json(tuning: ChainTuning) -> dict[str, list[float]]:
    """Flat field -> per-chain list (float32 values survive the JSON round trip exactly)."""
    return {"step_size": [float(v) for v in tuning.step_size],
            **{f"dual_averaging.{k}": [float(v) for v in getattr(tuning.dual_averaging, k)]
               for k in adaptation.DualAveragingState._fields}}


def tuning_from_json(data: dict[str, list[float]]) -> ChainTuning:
    arrays = {k: np.asarray(v, np.float32) for k, v in data.items()}
    return ChainTuning(arrays["step_size"], adaptation.DualAveragingState(
        *(arrays[f"dual_averaging.{k}"] for k in adaptation.DualAveragingState._fields)))
