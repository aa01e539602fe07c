"""The Ray executor: the chains split into contiguous blocks, one block per ChainActor.

Same interface as pipeline.executor.LocalExecutor. The coordinator (driver) keeps the schedule
and the outputs; actors keep their chains' positions between rounds. An actor holds the same
block of chains of both populations, which take turns (repair, then predict against the new
policies): one process per block, not two. Per `advance` the driver puts `others` into the
object store once, calls `advance` on every actor for that population and gathers the blocks in
chain order. Each actor builds its own jitted K-step updates from plain data (task name,
Method, RoundSettings, seed) with `jitted_population_update(envs.make_task(name), ...)`, never
from a pickled JAX function, derives its chains' keys from their global chain indices
(radium_core.keys.chain_round_keys), and calls the same one-chain kernel as every other
executor (pipeline.per_chain), so any layout gives LocalExecutor's chains bit for bit.

Layout (`ray.chains_per_actor`):
* an integer c >= 1: blocks of c chains (the last block may be smaller), ceil(n / c) actors;
  c = 1 is one actor per chain.
* "auto": the n chains split as evenly as possible over min(n, cluster CPUs) actors, so each
  population has every CPU while it runs: on a 2-core laptop, 2 actors of 5 chains, each on its
  own core. On a cluster with a CPU per chain this is one chain per actor.

Each actor asks for 1 CPU, or cluster CPUs / actors when a layout has more actors than CPUs,
and runs with XLA's CPU thread pool reduced (ACTOR_XLA_FLAGS) and the driver's JAX persistent
compilation cache. Actor 0 compiles the repair kernel while actor 1 compiles the prediction
kernel; the others then load both from the cache.

Faults: an actor that dies (killed, out of memory, its node lost) is restarted by Ray
(`ray.max_restarts`) and re-seeded by the driver with its chains' positions after the last
completed round; the round is then run again with the same keys, so the result equals an
undisturbed run's. Each actor knows the round its positions belong to; a restarted actor holds
none (its constructor takes only small arguments, the chains come with `ready` or the re-seed),
so it is detected, never trusted. An exception inside an actor (the task's simulation raising)
ends the run with ChainActorError naming the task, population, chains and round.
"""

from __future__ import annotations

import logging
import math
import os
import signal
import threading
import time
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np
import ray

from pipeline.executor import POPULATIONS, PopulationResult, local_cpus
from pipeline.per_chain import run_per_chain
from pipeline.runtime import project_dir
from pipeline.tuning import KernelOptions, as_numpy, concatenate_chains, slice_chains
from radium_core.methods import Method
from radium_core.rounds import RoundSettings

# One XLA thread per actor: XLA:CPU otherwise sizes its thread pool to every host core.
ACTOR_XLA_FLAGS = "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"
OBJECT_STORE_BYTES = 256 * 1024**2  # positions and per-chain figures only: small and fixed
# Ray pre-starts one idle default worker per CPU. Chain actors and sweep cells run with their own
# runtime_env, so those never serve them: they only cost start-up and idle CPU.
LOCAL_RAY_SYSTEM_CONFIG = {"enable_worker_prestart": False, "prestart_worker_first_driver": False}

log = logging.getLogger(__name__)
_started_ray = False  # whether this process's ray.init came from ensure_ray
_started_local_ray = False  # ... and started a private local Ray (no cluster address)
_init_seconds = 0.0  # how long that ray.init took


def ensure_ray(address: str | None = None) -> bool:
    """Connect to Ray, or start a local one, unless Ray is already initialised in this process.

    `address` (config ray.address), else $RAY_ADDRESS: connect to that cluster. Neither: start a
    new local Ray with this machine's cores, no dashboard and a fixed 256 MiB object store.
    Returns True if this call initialised Ray; an already-initialised Ray (e.g. a test session's
    cluster) is left alone and never shut down by the executor.
    """
    global _started_ray, _started_local_ray, _init_seconds
    if ray.is_initialized():
        return False
    start = time.perf_counter()
    address = address or os.environ.get("RAY_ADDRESS") or None
    sigterm_handler = _python_sigterm_handler()
    if address:
        ray.init(address=address, ignore_reinit_error=True)
    else:
        start_local_ray(local_cpus())
    if sigterm_handler is not None:
        # ray.init installs its C++ core's failure-signal handler for SIGTERM underneath Python's
        # (it prints a stack and aborts: exit -6, no checkpoint message, MLflow run left RUNNING);
        # the CLI's SIGTERM-as-Ctrl-C handler goes back in place
        signal.signal(signal.SIGTERM, sigterm_handler)
    _started_ray, _started_local_ray, _init_seconds = True, not address, time.perf_counter() - start
    return True


def _python_sigterm_handler():
    """The Python SIGTERM handler of this (main) thread's process, or None (default, ignored, or
    not the main thread, where signal handlers cannot be set)."""
    if threading.current_thread() is not threading.main_thread():
        return None
    handler = signal.getsignal(signal.SIGTERM)
    return handler if callable(handler) else None


def start_local_ray(num_cpus: int) -> None:
    """A private local Ray on this machine: `num_cpus` CPUs, no dashboard, a fixed object store,
    no pre-started idle workers."""
    ray.init(address="local", num_cpus=num_cpus, include_dashboard=False,
             object_store_memory=OBJECT_STORE_BYTES, ignore_reinit_error=True,
             _system_config=LOCAL_RAY_SYSTEM_CONFIG)


class ChainActorError(RuntimeError):
    """A chain actor failed for a reason a restart cannot fix (the task raised, or restarts ran out)."""


class ChainStateLost(RuntimeError):
    """Raised by an actor whose chain positions are not those of the round the driver expects."""


NO_STATE = -1  # the state round of an actor that holds no chains yet (just started or restarted)


def chain_blocks(num_chains: int, chains_per_actor: int | str, cluster_cpus: float) -> list[tuple[int, int]]:
    """Contiguous [start, stop) chain blocks of one population, one per actor (see the module doc)."""
    if num_chains < 1:
        raise ValueError(f"a population needs at least one chain, got {num_chains}")
    if chains_per_actor == "auto":
        actors = min(num_chains, max(1, int(cluster_cpus)))
        size, extra = divmod(num_chains, actors)  # the first `extra` blocks get one more chain
        bounds = np.cumsum([0] + [size + (i < extra) for i in range(actors)])
        return [(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:])]
    if isinstance(chains_per_actor, bool) or not isinstance(chains_per_actor, int) or chains_per_actor < 1:
        raise ValueError(f"chains_per_actor must be a positive integer or 'auto', got {chains_per_actor!r}")
    return [(start, min(start + chains_per_actor, num_chains))
            for start in range(0, num_chains, chains_per_actor)]


def pin_to_cpu(cpu: int | None) -> None:
    """Bind every thread of this process to core `cpu` (None: leave the OS scheduler alone).

    Two unpinned XLA processes on two cores can slow each other down; pinning keeps each on its
    own core. Only used on a local Ray that this run started (ray.pin_cpus).
    """
    if cpu is None or not hasattr(os, "sched_setaffinity"):
        return
    for tid in os.listdir("/proc/self/task") if os.path.isdir("/proc/self/task") else [0]:
        try:
            os.sched_setaffinity(int(tid), {cpu})
        except OSError:  # a thread that just ended
            pass


def actor_num_cpus(total_actors: int, cluster_cpus: float, largest_node_cpus: float = 0.0) -> float:
    """1 CPU per actor while the actors fit in the CPUs a cluster keeps after losing its largest
    node, else an equal whole-number split of those CPUs (Ray: 1e-4 steps).

    So the actors of a lost node can always restart on the nodes left; on one node
    (`largest_node_cpus` 0) the spare CPUs are all of them.
    """
    spare = (cluster_cpus - largest_node_cpus if 0 < largest_node_cpus < cluster_cpus
             else cluster_cpus)
    if total_actors <= spare:
        return 1.0
    return max(math.floor(1e4 / math.ceil(total_actors / max(spare, 1e-4))) / 1e4, 1e-4)


def actor_env_vars() -> dict[str, str]:
    """Environment of every chain actor, fixed before its first `import jax`."""
    env = {k: v for k, v in os.environ.items() if k.startswith("JAX_")}  # e.g. JAX_ENABLE_X64
    env["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} {ACTOR_XLA_FLAGS}".strip()
    env.update({k: v for k, v in os.environ.items() if k.startswith("RADIUM_")})  # e.g. task plugins
    env["RADIUM_PROJECT_DIR"] = str(project_dir())
    return env


def driver_cache_dir() -> str:
    """The driver's JAX persistent cache folder (tests set one), else <project dir>/.jax_cache."""
    import jax

    return (jax.config.jax_compilation_cache_dir or os.environ.get("RADIUM_JAX_CACHE_DIR")
            or str(project_dir() / ".jax_cache"))


@ray.remote(num_cpus=1)
class ChainActor:
    """The chains [a, b) of both populations and the jitted K-step updates that move them.

    One actor per block serves both populations: they take turns, so one process per core is
    enough, and each process imports JAX, builds the task and loads its kernels once.
    """

    def __init__(self, task_name: str, method: Method, settings: dict[str, RoundSettings],
                 seed: int, chain_indices: Sequence[int], cache_dir: str, cpu: int | None = None,
                 options: dict[str, KernelOptions] | None = None):
        # Only small arguments: Ray re-runs the constructor with them on a restart, and arguments
        # that went through the object store may be gone by then (ray-project/ray#53727). The
        # chains arrive with `ready`; a restarted actor holds none until the driver re-seeds it.
        start = time.perf_counter()
        self._cpu = cpu  # bound after start-up: while importing and tracing, any free core helps
        from pipeline.runtime import configure_jax

        configure_jax(cache_dir)
        from envs import make_task
        from pipeline.executor import jitted_population_update

        task = make_task(task_name)
        options = options or {}
        self._updates = {name: jitted_population_update(task, method, settings[name], pop_id,
                                                        options.get(name, KernelOptions()))
                         for name, pop_id in POPULATIONS.items()}
        self._seed = seed
        self._indices = np.asarray(chain_indices, np.int64)
        self._positions = {name: None for name in POPULATIONS}
        self._compiled = {}  # population -> its one-chain kernel, compiled by `ready`
        self._state_round = {name: NO_STATE for name in POPULATIONS}
        self._build_seconds = time.perf_counter() - start

    def set_positions(self, population: str, positions: np.ndarray, state_round: int) -> None:
        """Place `population`'s chains at `positions`, the state after round `state_round` (0: initial)."""
        positions = np.array(positions, np.float32)  # a private, writable copy
        if positions.shape[0] != self._indices.shape[0]:
            raise ValueError(f"actor holds {self._indices.shape[0]} chains, got {positions.shape[0]} positions")
        self._positions[population], self._state_round[population] = positions, int(state_round)

    def pid(self) -> int:
        return os.getpid()

    def node_id(self) -> str:
        """The Ray node this actor runs on (placement diagnostics and tests)."""
        return ray.get_runtime_context().get_node_id()

    def _run(self, population: str, round_index: int, tau: float, stochastic: bool,
             others: np.ndarray, tuning=None, adapt: bool = False):
        import jax

        from pipeline.executor import round_keys

        start = time.perf_counter()
        update = self._updates[population]
        keys = round_keys(self._seed, POPULATIONS[population], self._indices, round_index)
        if tuning is None:
            tuning = update.default_tuning(self._indices.shape[0])
        kernel = self._compiled.get(population)

        def call(*chain_args):
            args = update.arguments(*chain_args)
            return jax.device_get(update.jitted(*args) if kernel is None else kernel(*args))

        # the same calls as every other executor's (pipeline.per_chain), one after another on this core
        new_positions, logdensity, info, tuning = run_per_chain(
            call, keys, self._positions[population], np.asarray(others, np.float32), np.float32(tau),
            np.bool_(stochastic), tuning, np.bool_(adapt))
        return new_positions, logdensity, info, tuning, time.perf_counter() - start

    def ready(self, population: str, positions: np.ndarray, state_round: int,
              others: np.ndarray) -> dict[str, float]:
        """Take `population`'s chains, then compile its one-chain kernel ahead of time (or load
        it from the persistent cache), without running a round."""
        from pipeline.compile import compiled

        self.set_positions(population, positions, state_round)
        start = time.perf_counter()
        update = self._updates[population]
        self._compiled[population] = compiled(update.jitted, *update.one_chain_arguments(
            self._seed, POPULATIONS[population], int(self._indices[0]),
            self._positions[population][:1], others))
        seconds = time.perf_counter() - start
        if all(p is not None for p in self._positions.values()):
            pin_to_cpu(self._cpu)
        return {"build_seconds": self._build_seconds, "compile_seconds": seconds}

    def advance(self, population: str, round_index: int, state_round: int, tau: float,
                stochastic: bool, others: np.ndarray, tuning=None, adapt: bool = False):
        """Run round `round_index` of `population` from the state after `state_round`
        (ChainStateLost otherwise), each chain with its step size in `tuning` (this block's
        chains; None: the settings')."""
        held_round = self._state_round[population]
        if held_round != state_round:
            held = "no state" if held_round == NO_STATE else f"the state of round {held_round}"
            raise ChainStateLost(f"{population} chains {self._indices[0]}..{self._indices[-1]} hold "
                                 f"{held}, not that of round {state_round} (actor restarted?)")
        new_positions, logdensity, info, tuning, seconds = self._run(population, round_index, tau,
                                                                     stochastic, others, tuning, adapt)
        self._positions[population] = np.asarray(new_positions)
        self._state_round[population] = int(round_index)
        return (self._positions[population], np.asarray(logdensity), np.asarray(info.acceptance_rate),
                np.asarray(info.nan_count), np.asarray(info.grad_norm),
                np.asarray(info.metropolis_probability), as_numpy(tuning), seconds)


@dataclass
class PendingAdvance:
    """A submitted round of one population: what to re-run after a fault, and the calls in flight."""

    population: str
    round_index: int
    tau: float
    stochastic: bool
    others_ref: object  # ray.ObjectRef of the other population's positions
    start: float  # perf_counter at submit
    tuning: object = None  # ChainTuning of all chains, or None: the settings' step size
    adapt: bool = False
    refs: list = field(default_factory=list)


class RayExecutor:
    """Both populations' chains in ChainActor blocks (module doc: layout, CPUs, faults).

    Actors are started by the first set_populations (which knows the chain counts and shapes) and
    are ready, i.e. compiled, when it returns; `startup` then holds the timings and `restarts`
    counts the actor restarts survived. close() kills the actors, and shuts Ray down only if
    ensure_ray started it in this process.
    """

    def __init__(self, problem, method: Method, settings: dict[str, RoundSettings], seed: int,
                 address: str | None = None, chains_per_actor: int | str = "auto",
                 cache_dir: str | os.PathLike | None = None, max_restarts: int = 3,
                 reseed_timeout: float = 600.0, pin_cpus: bool | str = False,
                 options: dict[str, KernelOptions] | None = None):
        from envs import make_task
        from envs.registry import task_names
        from envs.task import Task

        if not isinstance(problem, Task) or problem.name not in task_names() \
                or make_task(problem.name) is not problem:
            raise ValueError("RayExecutor needs a registered task (envs.make_task(name)): "
                             f"actors rebuild it by name; got {problem!r}")
        chain_blocks(1, chains_per_actor, 1)  # reject a bad chains_per_actor before starting anything
        self._owns_ray = ensure_ray(address) or _started_ray
        self._task_name, self._method, self._settings, self._seed = problem.name, method, settings, seed
        self._options = {pop: (options or {}).get(pop, KernelOptions()) for pop in POPULATIONS}
        self._chains_per_actor = chains_per_actor
        self._cache_dir = str(cache_dir) if cache_dir is not None else driver_cache_dir()
        self._max_restarts, self._reseed_timeout = int(max_restarts), float(reseed_timeout)
        self._pin_cpus = pin_cpus
        self._actors: dict[str, list] = {}
        self._blocks: dict[str, list[tuple[int, int]]] = {}
        self._shapes: dict[str, tuple[int, ...]] = {}
        self._positions: dict[str, np.ndarray] = {}  # the driver's copy, after _state_round
        self._state_round: dict[str, int] = {}
        self.restarts = 0
        # ray_init_seconds: 0 when Ray was already up (a test session's cluster); local_ray: 1 when
        # this run started a Ray of its own on this machine
        self.startup: dict[str, float] = {"ray_init_seconds": _init_seconds if self._owns_ray else 0.0,
                                          "local_ray": float(self._owns_ray and _started_local_ray)}

    @property
    def layout(self) -> dict[str, list[tuple[int, int]]]:
        """Per population, the [start, stop) chain block of each actor."""
        return dict(self._blocks)

    def actor_pids(self) -> dict[str, list[int]]:
        """Per population, each of its actors' process id (both populations share the actors)."""
        return {name: ray.get([a.pid.remote() for a in actors]) for name, actors in self._actors.items()}

    def actor_nodes(self) -> dict[str, list[str]]:
        """Per population, the Ray node id of each actor (where the chains run)."""
        return {name: ray.get([a.node_id.remote() for a in actors]) for name, actors in self._actors.items()}

    def set_populations(self, thetas: np.ndarray, phis: np.ndarray, state_round: int = 0) -> None:
        positions = {"repair": np.array(thetas, np.float32), "predict": np.array(phis, np.float32)}
        self._positions = positions
        self._state_round = {name: int(state_round) for name in POPULATIONS}
        shapes = {name: p.shape for name, p in positions.items()}
        if self._actors and shapes == self._shapes:  # same layout: re-seed the running actors
            self._reseed()
            return
        self._kill_actors()
        start = time.perf_counter()
        cpus = float(ray.cluster_resources().get("CPU", 1.0))
        node_cpus = [n["Resources"].get("CPU", 0.0) for n in ray.nodes() if n["Alive"]]
        # several nodes with CPUs: leave room for the largest one's actors on the others
        largest = max(node_cpus) if sum(c > 0 for c in node_cpus) > 1 else 0.0
        self._blocks = {name: chain_blocks(p.shape[0], self._chains_per_actor, cpus)
                        for name, p in positions.items()}
        if len({p.shape[0] for p in positions.values()}) != 1:
            raise ValueError(f"both populations need the same number of chains, got "
                             f"{positions['repair'].shape[0]} and {positions['predict'].shape[0]}")
        blocks = self._blocks["repair"]
        total = len(blocks)  # one actor per block serves both populations
        options = {"num_cpus": actor_num_cpus(total, cpus, largest), "max_restarts": self._max_restarts,
                   "max_task_retries": 0,  # a lost call is re-run by the driver after re-seeding
                   # across nodes where a cluster has several: a lost node takes fewer chains with it
                   "scheduling_strategy": "SPREAD",
                   "runtime_env": {"env_vars": actor_env_vars()}}
        cores = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
        pin = self._pin_cpus is True or (self._pin_cpus == "auto" and self._owns_ray and cores)
        actors = [ChainActor.options(**options).remote(
                      self._task_name, self._method, self._settings, self._seed, list(range(a, b)),
                      self._cache_dir, cores[k % len(cores)] if pin and cores else None, self._options)
                  for k, (a, b) in enumerate(blocks)]  # actor k on core k when pinned
        self._actors = {name: actors for name in POPULATIONS}
        self.startup["pinned"] = float(bool(pin))
        self._shapes = shapes
        other = {"repair": ray.put(positions["predict"]), "predict": ray.put(positions["repair"])}
        # every actor calls the same one-chain kernel of a population: actor 0 compiles the repair
        # kernel while actor 1 compiles the prediction one, then all load the rest from the cache
        pairs = [(name, k) for k in range(total) for name in POPULATIONS]
        leaders = [("repair", 0), ("predict", 1 % total)]
        reports = []
        for group in (leaders, [pair for pair in pairs if pair not in leaders]):
            refs = [actors[k].ready.remote(name, positions[name][slice(*blocks[k])], int(state_round),
                                           other[name]) for name, k in group]
            reports += self._get(refs, "start-up", 0)
        self.startup.update({
            "actors": float(total), "actor_num_cpus": options["num_cpus"],
            "ready_seconds": time.perf_counter() - start,
            "max_build_seconds": max(r["build_seconds"] for r in reports),
            "max_compile_seconds": max(r["compile_seconds"] for r in reports)})

    def _get(self, refs, population: str, round_index: int):
        """ray.get, turning an exception raised inside an actor into ChainActorError (no retry)."""
        try:
            return ray.get(refs)
        except ray.exceptions.RayTaskError as err:
            if isinstance(err, ChainStateLost):
                raise
            where = ("while starting (building and compiling its kernel)" if population == "start-up"
                     else f"in round {round_index} ({population})")
            raise ChainActorError(f"task {self._task_name}: a chain actor raised {where}: "
                                  f"{_error_line(err)}") from err
        except ray.exceptions.RayActorError as err:
            if population == "start-up":
                raise ChainActorError(f"task {self._task_name}: a chain actor could not start: {err}") from err
            raise

    def _reseed(self) -> None:
        """Put every actor back at the driver's copy of its chains (waits for restarting actors)."""
        deadline = time.monotonic() + self._reseed_timeout
        while True:
            refs = [actor.set_positions.remote(name, self._positions[name][a:b], self._state_round[name])
                    for name in POPULATIONS
                    for actor, (a, b) in zip(self._actors[name], self._blocks[name])]
            try:
                ray.get(refs, timeout=max(deadline - time.monotonic(), 1.0))
                return
            except ray.exceptions.ActorUnavailableError:  # restarting: try again shortly
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.2)
            except ray.exceptions.GetTimeoutError as err:
                raise ChainActorError(f"task {self._task_name}: a restarted chain actor could not be "
                                      f"placed within {self._reseed_timeout:g} s (no CPU share free "
                                      f"on the nodes left?)") from err
            except ray.exceptions.RayActorError as err:
                raise ChainActorError(f"task {self._task_name}: a chain actor is gone for good "
                                      f"(ray.max_restarts={self._max_restarts} used up?): {err}") from err

    def submit(self, population: str, round_index: int, tau: float, stochastic: bool,
               others: np.ndarray, tuning=None, adapt: bool = False) -> "PendingAdvance":
        """Start round `round_index` of `population` on its actors; `result` waits for it."""
        if population not in self._actors:
            raise ValueError(f"population must be one of {', '.join(POPULATIONS)} after "
                             f"set_populations; got {population!r}")
        pending = PendingAdvance(population, int(round_index), float(tau), bool(stochastic),
                                 ray.put(np.asarray(others, np.float32)), time.perf_counter(),
                                 tuning=None if tuning is None else as_numpy(tuning), adapt=bool(adapt))
        self._launch(pending)
        return pending

    def _launch(self, pending: "PendingAdvance") -> None:
        blocks = self._blocks[pending.population]
        pending.refs = [actor.advance.remote(pending.population, pending.round_index,
                                             self._state_round[pending.population],
                                             pending.tau, pending.stochastic, pending.others_ref,
                                             None if pending.tuning is None
                                             else slice_chains(pending.tuning, a, b), pending.adapt)
                        for actor, (a, b) in zip(self._actors[pending.population], blocks)]

    def result(self, pending: "PendingAdvance") -> PopulationResult:
        """The chains after the submitted round, gathered in chain order (re-runs it after a fault)."""
        population, round_index = pending.population, pending.round_index
        while True:
            try:
                blocks = self._get(pending.refs, population, round_index)
                break
            except (ray.exceptions.RayActorError, ChainStateLost) as err:
                self.restarts += 1
                if self.restarts > self._max_restarts:
                    raise ChainActorError(
                        f"task {self._task_name}: {self.restarts} chain actor failures, more than "
                        f"ray.max_restarts={self._max_restarts}; last: {err}") from err
                log.warning("chain actor lost in round %d (%s); re-seeding from round %d and "
                            "running the round again", round_index, type(err).__name__,
                            self._state_round[population])
                self._reseed()
                self._launch(pending)
        positions, logdensity, acceptance, nans, grad_norm, probability, tunings, seconds = zip(*blocks)
        result = PopulationResult(
            positions=np.concatenate(positions), logdensity=np.concatenate(logdensity),
            acceptance_rate=np.concatenate(acceptance), nan_count=np.concatenate(nans),
            grad_norm=np.concatenate(grad_norm), metropolis_probability=np.concatenate(probability),
            tuning=concatenate_chains(tunings), compute_seconds=max(seconds))
        result.overhead_seconds = max(time.perf_counter() - pending.start - result.compute_seconds, 0.0)
        self._positions[population] = result.positions
        self._state_round[population] = round_index
        return result

    def advance(self, population: str, round_index: int, tau: float, stochastic: bool,
                others: np.ndarray, tuning=None, adapt: bool = False) -> PopulationResult:
        return self.result(self.submit(population, round_index, tau, stochastic, others, tuning, adapt))

    def _kill_actors(self) -> None:
        for actor in {id(a): a for actors in self._actors.values() for a in actors}.values():
            ray.kill(actor, no_restart=True)
        self._actors.clear()

    def close(self) -> None:
        global _started_ray, _started_local_ray
        if ray.is_initialized():
            self._kill_actors()
            if self._owns_ray:
                ray.shutdown()
                _started_ray = _started_local_ray = False
        self._actors.clear()
        self._owns_ray = False



def _error_line(err: "ray.exceptions.RayTaskError") -> str:
    """The original exception's type and last message line (JAX callback errors carry a traceback)."""
    cause = err.cause if err.cause is not None else err
    lines = [line.strip() for line in str(cause).splitlines() if line.strip()]
    return f"{type(cause).__name__}: {lines[-1] if lines else ''}"
