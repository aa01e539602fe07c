"""The executor seam: who runs the chains. The coordinator only talks to this interface.

An executor holds both populations' chains and advances one population per call; what goes in
and comes out are small numpy arrays, so a distributed executor (Ray actors holding chain
subsets) slots in behind the same methods without touching radium_core. Its statistics (actor
restarts, start-up timings) are part of the interface, so the coordinator reads them directly.
"""

from __future__ import annotations

import dataclasses
import functools
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np

from radium_core import keys as chain_keys
from radium_core.methods import Method
from radium_core.rounds import (ChainTuning, RoundSettings, SamplerNumbers,
                                make_parametric_population_update, sampler_numbers)
from pipeline.config import RayConfig
from pipeline.per_chain import run_per_chain
from pipeline.tuning import (KernelOptions, as_numpy, cached_population_scale, fixed,
                             population_scale, task_for_kernels)

POPULATIONS = {"repair": chain_keys.REPAIR, "predict": chain_keys.PREDICT}


@dataclass
class PopulationResult:
    """One population's chains after a round (arrays over chains)."""

    positions: np.ndarray  # (chains, dim)
    logdensity: np.ndarray  # (chains,)
    acceptance_rate: np.ndarray  # (chains,)
    nan_count: np.ndarray  # (chains,)
    grad_norm: np.ndarray  # (chains,)
    metropolis_probability: np.ndarray  # (chains,) mean over the round's steps (what adaptation steers)
    tuning: ChainTuning  # each chain's step size (and adaptation state) after the round
    compute_seconds: float = 0.0  # the jitted update itself (distributed: the slowest worker's)
    overhead_seconds: float = 0.0  # the rest of advance(): transfers, scheduling, waiting (0 in-process)


class ChainExecutor(Protocol):
    # chain failures survived so far (actor restarts; 0 for an executor that cannot lose chains)
    restarts: int
    # what the last set_populations spent starting up: seconds, counts and 0/1 flags by name
    startup: dict[str, float]

    def set_populations(self, thetas: np.ndarray, phis: np.ndarray, state_round: int = 0) -> None:
        """Place (or re-seed) all chains at these positions: the state after round `state_round`."""

    def advance(self, population: str, round_index: int, tau: float, stochastic: bool,
                others: np.ndarray, tuning: ChainTuning | None = None,
                adapt: bool = False) -> PopulationResult:
        """Run one round (K steps) of `population` ('repair' | 'predict') against `others`, each
        chain with its step size in `tuning` (None: the settings' step), adapting it if `adapt`."""

    def submit(self, population: str, round_index: int, tau: float, stochastic: bool,
               others: np.ndarray, tuning: ChainTuning | None = None, adapt: bool = False):
        """Start what `advance` does and return at once; `result(handle)` waits for it, so the
        coordinator can evaluate the previous round meanwhile."""

    def result(self, handle) -> PopulationResult:
        ...

    def close(self) -> None:
        ...


def local_cpus() -> int:
    """The cores this process may run on."""
    import os

    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def chain_threads() -> int:
    """Threads the local executor runs chains on: $RADIUM_CHAIN_THREADS (a sweep's cells, one
    CPU each, set 1), else one per core."""
    import os

    value = os.environ.get("RADIUM_CHAIN_THREADS", "")
    return int(value) if value.isdigit() and int(value) > 0 else local_cpus()


@functools.lru_cache(maxsize=1)
def _jitted_round_keys():
    import jax

    return jax.jit(chain_keys.chain_round_keys, static_argnums=(0, 1))


def round_keys(seed: int, population: int, chain_indices: np.ndarray, round_index: int):
    """chain_round_keys as one compiled call: un-jitted it is a handful of small JAX dispatches,
    a few milliseconds per round on the host that the chains would wait for."""
    return _jitted_round_keys()(int(seed), int(population), np.asarray(chain_indices, np.int32),
                                np.int32(round_index))


def with_jitted_cost_batch(problem):
    """`problem` with its `cost_batch` (and `cost_grid`, if set) under jax.jit, so a kernel traces
    the simulator once.

    A population update evaluates its log-density twice (the sampler's init and its step), each
    a vmapped `cost_batch`; jit's trace cache serves the second evaluation, and the other
    population's update too when both use the same object, instead of tracing the simulator
    again. The computation is the same (an inner jit is inlined).
    """
    import jax

    grid = problem.cost_grid
    return dataclasses.replace(problem, cost_batch=jax.jit(problem.cost_batch),
                               **({} if grid is None else {"cost_grid": jax.jit(grid)}))


@functools.lru_cache(maxsize=16)
def _task_with_jitted_cost_batch(task_name: str, options: KernelOptions):
    from envs import make_task

    return with_jitted_cost_batch(task_for_kernels(make_task(task_name), options))


@functools.lru_cache(maxsize=32)
def _jitted_update(task_name: str, method: Method, steps_per_round: int, population: int,
                   options: KernelOptions):
    import jax

    problem = _task_with_jitted_cost_batch(task_name, options)
    return jax.jit(make_parametric_population_update(problem, method, steps_per_round, population))


@dataclass(frozen=True)
class PopulationUpdate:
    """A jitted parametric population update and the sampler numbers it runs with.

    `update(keys, positions, others, tau, stochastic)` as radium_core's; the numbers travel as
    float32 arguments, so another step size or scale reuses the compiled kernel (and the
    persistent compilation cache) instead of compiling anew.
    """

    jitted: object  # jax.jit of make_parametric_population_update(...)
    # () float32 arrays and the (dim,) preconditioner (arrays, not scalars: pipeline.compile keys
    # them by shape)
    numbers: SamplerNumbers

    def default_tuning(self, chains: int) -> ChainTuning:
        """Every chain at the settings' fixed step size."""
        return fixed(np.full(chains, self.numbers.step_size, np.float32))

    def arguments(self, keys, positions, others, tau, stochastic, tuning=None, adapt=False) -> tuple:
        if tuning is None:
            tuning = self.default_tuning(positions.shape[0])
        return (keys, positions, others, tau, stochastic, self.numbers, tuning, np.bool_(adapt))

    def one_chain_arguments(self, seed: int, population: int, chain: int, position: np.ndarray,
                            others: np.ndarray) -> tuple:
        """The arguments of one chain's kernel call (chain `chain`, round 1, position (1, dim)):
        what every executor compiles ahead of time, since each call advances one chain."""
        keys = round_keys(seed, population, np.asarray([chain]), 1)
        return self.arguments(keys, position, np.asarray(others, np.float32), np.float32(1.0),
                              np.bool_(True))

    def __call__(self, keys, positions, others, tau, stochastic, tuning=None, adapt=False):
        return self.jitted(*self.arguments(keys, positions, others, tau, stochastic, tuning, adapt))


def jitted_population_update(problem, method: Method, settings: RoundSettings, population: int,
                             options: KernelOptions = KernelOptions()) -> PopulationUpdate:
    """The population update for `settings` and `options`, jitted once per (task, method, K,
    population, options) and shared by every run in this process for a registered task (tests
    and sweeps trace once)."""
    from envs import make_task
    from envs.registry import task_names

    name = "repair" if population == chain_keys.REPAIR else "predict"
    registered = problem.name in task_names() and make_task(problem.name) is problem
    scale = (cached_population_scale(problem.name, name, options.preconditioner) if registered
             else population_scale(problem, name, options.preconditioner))
    numbers = SamplerNumbers(*(np.asarray(v, np.float32)
                               for v in sampler_numbers(settings._replace(scale=scale))))
    if registered:
        return PopulationUpdate(_jitted_update(problem.name, method, settings.steps_per_round,
                                               population, options), numbers)
    import jax

    return PopulationUpdate(jax.jit(make_parametric_population_update(
        with_jitted_cost_batch(task_for_kernels(problem, options)), method, settings.steps_per_round,
        population)), numbers)


class LocalExecutor:
    """Both populations' chains in this process: one jitted K-step update per population, called
    once per chain (pipeline.per_chain), side by side on a thread per core."""

    def __init__(self, problem, method: Method, settings: dict[str, RoundSettings], seed: int,
                 options: dict[str, KernelOptions] | None = None):
        self._seed = seed
        self._chain_pool = None  # the threads that run the chains' calls, started on first use
        options = options or {}
        self._jitted = {name: jitted_population_update(problem, method, settings[name], pop_id,
                                                       options.get(name, KernelOptions()))
                        for name, pop_id in POPULATIONS.items()}
        self._updates: dict = {}  # compiled for the current shapes by set_populations
        self._positions: dict[str, np.ndarray] = {}
        self._kernel_thread = None  # runs submitted updates, so that each one's time is its own
        self.restarts = 0  # in-process chains are never lost
        self.startup: dict[str, float] = {}

    def set_populations(self, thetas: np.ndarray, phis: np.ndarray, state_round: int = 0) -> None:
        start = time.perf_counter()
        self._positions = {"repair": np.asarray(thetas, np.float32),
                           "predict": np.asarray(phis, np.float32)}
        self._compile(self._positions["repair"], self._positions["predict"])
        self.startup = {"compile_seconds": time.perf_counter() - start}

    def _compile(self, thetas: np.ndarray, phis: np.ndarray) -> None:
        """AOT-compile both populations' updates for these shapes, side by side (pipeline.compile)."""
        from pipeline.compile import compile_in_background

        others = {"repair": phis, "predict": thetas}
        jobs = {}
        for name, update in self._jitted.items():
            jobs[name] = (update.jitted, update.one_chain_arguments(
                self._seed, POPULATIONS[name], 0, self._positions[name][:1], others[name]))
        futures = compile_in_background(jobs)
        self._updates = {name: future.result() for name, future in futures.items()}

    def submit(self, population: str, round_index: int, tau: float, stochastic: bool,
               others: np.ndarray, tuning: ChainTuning | None = None, adapt: bool = False):
        """Start the compiled update in the kernel thread and return at once; the caller may
        checkpoint and log meanwhile without that time counting as the update's."""
        from concurrent.futures import ThreadPoolExecutor

        import jax

        compiled, update = self._updates[population], self._jitted[population]
        positions = self._positions[population]
        keys = round_keys(self._seed, POPULATIONS[population], np.arange(positions.shape[0]),
                          round_index)
        if tuning is None:
            tuning = update.default_tuning(positions.shape[0])

        def call(*block_args):
            return jax.device_get(compiled(*update.arguments(*block_args)))

        if self._chain_pool is None:
            self._chain_pool = ThreadPoolExecutor(max_workers=chain_threads(),
                                                  thread_name_prefix="radium-chains")

        def run():
            start = time.perf_counter()
            out = run_per_chain(call, keys, positions, np.asarray(others, np.float32),
                                np.float32(tau), np.bool_(stochastic), tuning, np.bool_(adapt),
                                self._chain_pool.map)
            return out, time.perf_counter() - start

        if self._kernel_thread is None:
            self._kernel_thread = ThreadPoolExecutor(max_workers=1, thread_name_prefix="radium-kernel")
        return population, self._kernel_thread.submit(run)

    def advance(self, population: str, round_index: int, tau: float, stochastic: bool,
                others: np.ndarray, tuning: ChainTuning | None = None,
                adapt: bool = False) -> PopulationResult:
        return self.result(self.submit(population, round_index, tau, stochastic, others, tuning, adapt))

    def result(self, handle) -> PopulationResult:
        population, future = handle
        (new_positions, logdensity, info, tuning), elapsed = future.result()
        self._positions[population] = np.asarray(new_positions)
        return PopulationResult(
            positions=np.asarray(new_positions), logdensity=np.asarray(logdensity),
            acceptance_rate=np.asarray(info.acceptance_rate),
            nan_count=np.asarray(info.nan_count), grad_norm=np.asarray(info.grad_norm),
            metropolis_probability=np.asarray(info.metropolis_probability),
            tuning=as_numpy(tuning), compute_seconds=elapsed)

    def close(self) -> None:
        self._updates.clear()
        if self._kernel_thread is not None:
            self._kernel_thread.shutdown(wait=False, cancel_futures=True)
            self._kernel_thread = None
        if self._chain_pool is not None:
            self._chain_pool.shutdown(wait=False, cancel_futures=True)
            self._chain_pool = None


EXECUTOR_BENCHMARK = Path(__file__).resolve().parent.parent / "benchmarks/results/executors_power57.json"


def single_machine_advice(executor: str, startup: dict[str, float],
                          benchmark: Path = EXECUTOR_BENCHMARK) -> str | None:
    """One line for a run that started its own local Ray, if bench_executors.py's committed executor
    comparison found executor=local faster on one machine (None otherwise)."""
    import json

    if executor != "ray" or not startup.get("local_ray") or not benchmark.is_file():
        return None
    medians = json.loads(benchmark.read_text())["medians"]
    ratio = medians["local"]["wall_s_warm"] / medians["ray_auto"]["wall_s_warm"]
    if ratio >= 1.0:
        return None
    return (f"executor: this run started a Ray of its own on this machine; on one machine "
            f"executor=local took {ratio:.2f}x ray's wall time for power57 in benchmarks/bench_executors.py "
            f"({benchmark.relative_to(benchmark.parents[2])}), with the same results: "
            f"EXECUTOR=local is the faster choice here, ray pays on a cluster (docs/cluster.md)")


def prepare_executor(name: str, ray_config: RayConfig | None = None) -> None:
    """Process set-up an executor needs before the driver's first JAX operation.

    executor=ray: connect to (or start) Ray now, because ray.init starts processes and JAX warns
    about forking once its backend is up. The coordinator calls this first thing.
    """
    if name == "ray":
        from pipeline.ray_executor import ensure_ray

        ensure_ray((ray_config or RayConfig()).address)


def make_executor(name: str, problem, method: Method, settings: dict[str, RoundSettings],
                  seed: int, ray_config: RayConfig | None = None,
                  options: dict[str, KernelOptions] | None = None) -> ChainExecutor:
    """The executor called `name`; `ray_config` (pipeline.config.RayConfig) is used by 'ray' only."""
    if name == "local":
        return LocalExecutor(problem, method, settings, seed, options)
    if name == "ray":
        from pipeline.ray_executor import RayExecutor  # imports ray: only when asked for

        ray_config = ray_config or RayConfig()
        return RayExecutor(problem, method, settings, seed, options=options,
                           address=ray_config.address, chains_per_actor=ray_config.chains_per_actor,
                           max_restarts=ray_config.max_restarts, pin_cpus=ray_config.pin_cpus)
    raise ValueError(f"executor must be one of: local, ray; got {name!r}")
