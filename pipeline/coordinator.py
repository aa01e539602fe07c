"""The coordinator: runs the RADIUM rounds through an executor, evaluates, logs and writes the run.

Per round it computes tau and the quench flags, asks the executor to repair (against the current
failures) and then predict (against the new policies), tests the current best policy, and logs.
It is the only writer of MLflow and of the run folder. The evaluation kernels live in
`pipeline.evaluator`, the Ctrl-C handling in `pipeline.interrupts`.
"""

from __future__ import annotations

import contextlib
import secrets
import sys
import time
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.config import ExperimentConfig
from pipeline.evaluator import PolicyEvaluator, check_finite
from pipeline.interrupts import Interrupted, interrupt_guard
from pipeline.runtime import configure_jax, project_dir


@dataclass
class RunResult:
    run_id: str
    run_dir: Path
    summary: dict[str, Any]
    final_theta: np.ndarray  # (theta_dim,)
    final_phis: np.ndarray  # (chains, phi_dim)


def new_run_id() -> str:
    return f"{time.strftime('%Y%m%d-%H%M%S')}-{secrets.token_hex(3)}"


def round_settings(config: ExperimentConfig, options=None):
    """Each population's RoundSettings; `options` (pipeline.tuning.kernel_options) sets the
    repair prior's weight (the Gaussian prior's relative scale enters there)."""
    from pipeline.tuning import KernelOptions, prior_weight
    from radium_core.rounds import RoundSettings

    options = options or {}

    def make(name, section):
        step = section.initial_step_size if section.step_size == "auto" else section.step_size
        weight = prior_weight(config, options.get(name, KernelOptions()), section.prior_weight)
        return RoundSettings(steps_per_round=config.steps_per_round, step_size=step,
                             grad_clip=section.grad_clip, potential_scale=section.potential_scale,
                             prior_weight=weight,
                             perturbation_stddev=config.l2c.perturbation_stddev,
                             baseline_update_rate=config.l2c.baseline_update_rate)

    return {"repair": make("repair", config.repair), "predict": make("predict", config.predict)}


def _prefixed(prefix: str, m: dict[str, Any]) -> dict[str, float]:
    out = {}
    for k, v in m.items():
        if k == "failure_rate_ci":
            out[f"{prefix}/failure_rate_ci_low"], out[f"{prefix}/failure_rate_ci_high"] = v
        else:
            out[f"{prefix}/{k}"] = v
    return out


def runs_root(config: ExperimentConfig) -> Path:
    """The runs folder (output.runs_dir; a relative path is taken from the project dir)."""
    runs_dir = Path(config.output.runs_dir)
    return runs_dir if runs_dir.is_absolute() else project_dir() / runs_dir


def run_dir_for(config: ExperimentConfig, run_id: str) -> Path:
    return runs_root(config) / config.task / run_id


# Fields a resumed run may change: where and how it runs, never what it computes.
RESUME_OVERRIDABLE = ("executor", "ray.", "output.progress", "output.export_bundle", "output.views",
                      "output.runs_dir", "tracking.uri", "tracking.enabled")


def resume_experiment(run_id: str, overrides: tuple[str, ...] | list[str] = (), task: str | None = None,
                      console=None, tracker=None) -> RunResult:
    """Continue run `run_id` from its last checkpointed round, into the same MLflow run.

    The config is the run's own (from its checkpoint); only where it runs may be overridden
    (RESUME_OVERRIDABLE), so the result equals that of an uninterrupted run.
    """
    from pipeline.checkpoint import CheckpointError, find_run_dir, load_checkpoint
    from pipeline.config import ConfigError, _set_dotted, config_from_dict, parse_override

    from pipeline.config import OutputConfig

    # the run's own config is only known once found: output.runs_dir=... says where to look
    given = dict(parse_override(text) for text in overrides)
    runs_dir = Path(str(given.get("output.runs_dir", OutputConfig().runs_dir)))
    root = runs_dir if runs_dir.is_absolute() else project_dir() / runs_dir
    run_dir = find_run_dir(root, run_id, task)
    if (run_dir / "summary.json").exists():
        raise CheckpointError(f"resume: run {run_id} already finished ({run_dir / 'summary.json'})")
    checkpoint = load_checkpoint(run_dir)
    data = dict(checkpoint.config)
    for text in overrides:
        key, value = parse_override(text)
        if not any(key == f or (f.endswith(".") and key.startswith(f)) for f in RESUME_OVERRIDABLE):
            raise ConfigError(f"resume: {key} cannot change when resuming (the result would differ "
                              f"from the interrupted run's); allowed: {', '.join(RESUME_OVERRIDABLE)}")
        _set_dotted(data, key, value)
    config = config_from_dict(data)
    return run_experiment(config, run_id=run_id, console=console, checkpoint=checkpoint,
                          tracker=tracker)


def run_experiment(config: ExperimentConfig, run_id: str | None = None, console=None,
                   checkpoint=None, tracker=None) -> RunResult:
    """Run one experiment end to end and write runs/<task>/<run_id>/ (checkpointed every round).

    With `checkpoint` (pipeline.checkpoint.Checkpoint, see resume_experiment) the run continues
    after the checkpoint's round instead of starting over. `tracker` replaces the MLflow tracker
    the config asks for (a sweep cell records its calls and the sweep's driver replays them).
    """
    wall_start = time.perf_counter()
    from pipeline.executor import make_executor, prepare_executor

    prepare_executor(config.executor, config.ray)  # executor=ray: ray.init before any JAX op
    configure_jax()
    from rich.console import Console

    from envs import make_task
    from pipeline.checkpoint import Checkpoint, save_checkpoint
    from pipeline.outputs import write_run_outputs
    from pipeline.progress import RoundDisplay, print_summary
    from pipeline.tracking import make_tracker
    from radium_core.keys import init_keys
    from radium_core.methods import get_method
    from pipeline.policy_source import starting_thetas
    from pipeline.tuning import StepSizes, kernel_options, tuning_from_json, tuning_to_json
    from radium_core.rounds import round_schedule

    console = console or Console(stderr=True)
    task = make_task(config.task)
    method = get_method(config.method)._replace(quench_dps_only=config.quench_dps_only)
    options = kernel_options(config, task)
    step_sizes = StepSizes(config, method)
    run_id = checkpoint.run_id if checkpoint is not None else (run_id or new_run_id())
    run_dir = run_dir_for(config, run_id)

    from hardware_export.provenance import git_revision

    code = git_revision() or "unknown"  # the code this process runs, read before any round
    keys = init_keys(config.seed)
    test_phis = np.asarray(task.sample_phi(keys.test_set, config.evaluation.test_set_size), np.float32)
    first_round = (checkpoint.round_index if checkpoint is not None else 0) + 1
    failures_only_rounds = not method.repair or any(i % config.evaluation.test_every and i != config.rounds
                                                    for i in range(first_round, config.rounds + 1))
    evaluator = PolicyEvaluator(task, config.chains, test_phis.shape[0],  # compiles in background
                                config.evaluation.batch_size, failures_only_rounds,
                                config.evaluation.workers)
    if checkpoint is None:
        state = Checkpoint(
            round_index=0, best_chain=0, initial={}, repaired={}, history=[],
            config=config.to_dict(), run_id=run_id,
            thetas=starting_thetas(config, task, method,
                                   np.asarray(task.init_theta(keys.init_theta, config.chains), np.float32)),
            phis=np.asarray(task.sample_phi(keys.init_phi, config.chains), np.float32),
            theta_logdensity=np.full(config.chains, -np.inf, np.float32),
            phi_logdensity=np.full(config.chains, -np.inf, np.float32),
            extra={"git": code})
    else:
        state = checkpoint
        state.config = config.to_dict()
    previous_seconds = state.elapsed_seconds

    experiment = config.tracking.experiment or f"radium-{config.task}"
    tracker = tracker or make_tracker(
        config.tracking.enabled, config.tracking.uri, experiment, run_id,
        tags={"task": config.task, "method": config.method, "seed": str(config.seed),
              "radium.run_id": run_id, "executor": config.executor},
        resume_run_id=state.mlflow_run_id if checkpoint is not None else None)
    state.mlflow_run_id = tracker.run_id
    # a sweep cell's recorder starts empty even when the cell resumes: it must record all of it
    record_all = checkpoint is None or getattr(tracker, "starts_empty", False)
    if record_all:
        tracker.log_params({**config.flat_params(), "task.theta_dim": task.theta_dim,
                            "task.phi_dim": task.phi_dim, "task.failure_level": task.failure_level,
                            **{f"method.{k}": v for k, v in method._asdict().items()},
                            "sample_budget": config.rounds * config.steps_per_round * config.chains})
    if checkpoint is not None:
        tracker.set_tags({"resumed_from_round": str(state.round_index), "executor": config.executor})
    executor = make_executor(config.executor, task, method, round_settings(config, options),
                             config.seed, ray_config=config.ray, options=options)
    # each population's per-chain step sizes, as the next round starts from them
    tunings = ({name: tuning_from_json(data) for name, data in state.extra["tuning"].items()}
               if "tuning" in state.extra else
               {name: step_sizes.initial(name) for name in ("repair", "predict")})
    state_tunings = dict(tunings)  # those of the last completed (checkpointed) round
    status = "FAILED"

    checkpointed = [checkpoint is not None]  # until then a Ctrl-C leaves nothing to resume

    def save(round_index: int) -> None:
        checkpointed[0] = True
        state.round_index = round_index
        state.elapsed_seconds = previous_seconds + time.perf_counter() - wall_start
        state.extra["actor_restarts"] = int(getattr(executor, "restarts", 0))
        state.extra["tuning"] = {name: tuning_to_json(t) for name, t in state_tunings.items()}
        save_checkpoint(run_dir, state)

    try:
        executor.set_populations(state.thetas, state.phis, state_round=state.round_index)
        startup = getattr(executor, "startup", None) or {}  # RayExecutor: actor start-up timings
        tracker.log_metrics({f"time/startup/{k}": v for k, v in startup.items()
                             if isinstance(v, (int, float))}, step=state.round_index)
        if checkpoint is None:
            _, initial_costs = evaluator.costs(state.thetas[0], state.phis, test_phis)
            check_finite(task.name, "test-set cost of the initial policy", initial_costs, 0)
            state.initial = state.repaired = evaluator.statistics(initial_costs, "test")
            save(0)
            tracker.log_metrics(_prefixed("test", state.initial), step=0)
        else:  # rounds checkpointed but not logged before the interruption
            if record_all:
                tracker.log_metrics(_prefixed("test", state.initial), step=0)
            logged = tracker.last_step("tau")
            for row in state.history:
                if row["round"] > logged:
                    tracker.log_metrics({k: v for k, v in row.items() if k != "round"}, step=row["round"])

        with contextlib.ExitStack() as stack:
            interrupted = stack.enter_context(interrupt_guard())
            display = stack.enter_context(RoundDisplay(
                config.rounds, f"{config.task}/{config.method}", enabled=config.output.progress,
                console=console, first_round=first_round))
            def schedule_of(i: int):
                sched = round_schedule(method, i, config.rounds, config.quench_rounds,
                                       config.tempering_alpha)
                return float(sched.tau), bool(sched.repair_stochastic), bool(sched.predict_stochastic)

            def submit(population: str, i: int, others: np.ndarray):
                tau, repair_noise, predict_noise = schedule_of(i)
                noise = repair_noise if population == "repair" else predict_noise
                return executor.submit(population, i, tau, noise, others, tunings[population],
                                       step_sizes.adapts(population, i))

            def take(population: str, i: int, res) -> dict[str, float]:
                """Keep round i's step sizes for round i + 1; their figures for the round's row."""
                tunings[population] = step_sizes.after_round(population, i, res.tuning)
                return {f"{population}/step_size": float(np.exp(np.mean(np.log(res.tuning.step_size)))),
                        f"{population}/metropolis_probability": float(np.mean(res.metropolis_probability))}

            evaluations = ThreadPoolExecutor(max_workers=1, thread_name_prefix="radium-eval")
            stack.callback(evaluations.shutdown, wait=False, cancel_futures=True)

            def evaluate(i: int, thetas: np.ndarray, phis: np.ndarray, best: int):
                """Round i's figures of its best policy (runs in a thread, next to round i+1)."""
                eval_start = time.perf_counter()
                # a method that does not repair keeps the initial policy: its test figures stand
                with_test = method.repair and (i % config.evaluation.test_every == 0 or i == config.rounds)
                if with_test:
                    failure_costs, test_costs = evaluator.costs(thetas[best], phis, test_phis)
                else:
                    failure_costs = evaluator.failure_costs(thetas[best], phis)
                check_finite(task.name, "predicted-failure cost", failure_costs, i)
                out = _prefixed("predicted", evaluator.statistics(failure_costs, "failure"))
                repaired = None
                if with_test:
                    check_finite(task.name, "test-set cost", test_costs, i)
                    repaired = evaluator.statistics(test_costs, "test")
                    out.update(_prefixed("test", repaired))
                out["time/evaluation_seconds"] = time.perf_counter() - eval_start
                return out, repaired, failure_costs

            last_finish = time.perf_counter()
            last_failure_costs = None  # the last finished round's, of its best policy

            def finish(i: int, snapshot: tuple, m: dict, evaluation) -> None:
                """Round i is complete: take its state, checkpoint it, then log and show it."""
                nonlocal last_finish, last_failure_costs
                metrics, repaired, last_failure_costs = evaluation.result()
                m.update(metrics)
                (state.thetas, state.phis, state.theta_logdensity, state.phi_logdensity,
                 state.best_chain, round_tunings) = snapshot
                state_tunings.update(round_tunings)
                if repaired is not None:
                    state.repaired = repaired
                m["best_chain"] = state.best_chain
                m["faults/actor_restarts"] = float(getattr(executor, "restarts", 0))
                now = time.perf_counter()
                m["time/round_seconds"], last_finish = now - last_finish, now
                state.history.append({"round": i, **m})
                save(i)  # checkpoint first: a round in MLflow is always a round on disk
                tracker.log_metrics(m, step=i)
                display.round_done(i, m)

            # Pipelined: round i+1's repair needs only round i's failures, so it is submitted as
            # soon as round i's prediction is back, and round i is evaluated in a thread while
            # round i+1 runs; round i is checkpointed and logged once its evaluation is done,
            # while round i+1's prediction runs (the executors' submit returns at once).
            thetas, phis = state.thetas, state.phis
            theta_logdensity, phi_logdensity = state.theta_logdensity, state.phi_logdensity
            # in-process kernels + a task whose cost calls LAPACK: no overlap (see blocks_xla_pool)
            serial_evaluation = config.executor == "local" and evaluator.blocks_xla_pool
            loop_start = last_finish = time.perf_counter()
            pending = submit("repair", first_round, state.phis) if method.repair and first_round <= config.rounds else None
            unfinished = None  # (round, snapshot, metrics, evaluation future) awaiting finish
            for i in range(first_round, config.rounds + 1):
                if interrupted.is_set():
                    raise KeyboardInterrupt
                tau, repair_noise, predict_noise = schedule_of(i)
                m: dict[str, float] = {"tau": tau, "repair/noise": float(repair_noise),
                                       "predict/noise": float(predict_noise)}
                if method.repair:
                    res = executor.result(pending)
                    pending = None
                    check_finite(task.name, "repair log-density", res.logdensity, i)
                    thetas, theta_logdensity = res.positions, res.logdensity
                    m.update(_population_metrics("repair", res), **take("repair", i, res))
                # round i's prediction is in flight while round i-1 is checkpointed and logged
                predicting = submit("predict", i, thetas) if method.predict else None
                if unfinished is not None:
                    finish(*unfinished)
                    unfinished = None
                if method.predict:
                    res = executor.result(predicting)
                    check_finite(task.name, "failure log-density", res.logdensity, i)
                    phis, phi_logdensity = res.positions, res.logdensity
                    m.update(_population_metrics("predict", res), **take("predict", i, res))
                best = int(np.argmax(theta_logdensity)) if method.repair else 0
                evaluation = None
                if serial_evaluation:  # finished before the next kernel is in flight
                    evaluation = Future()
                    evaluation.set_result(evaluate(i, thetas, phis, best))
                if method.repair and i < config.rounds:
                    pending = submit("repair", i + 1, phis)
                snapshot = (thetas, phis, theta_logdensity, phi_logdensity, best, dict(tunings))
                unfinished = (i, snapshot, m,
                              evaluation or evaluations.submit(evaluate, i, thetas, phis, best))
            if unfinished is not None:
                finish(*unfinished)
            if interrupted.is_set():
                raise KeyboardInterrupt

        timing = {"setup_seconds": loop_start - wall_start,
                  "round_loop_seconds": time.perf_counter() - loop_start,
                  "evaluation_overlaps_kernels": not serial_evaluation,
                  "executor_startup": {k: v for k, v in startup.items() if isinstance(v, (int, float))}}
        best = state.best_chain
        final_theta = state.thetas[best]
        # the last round evaluated this very policy on these failures; a resumed run whose rounds
        # were all done before the interruption evaluates them here
        failure_costs = last_failure_costs  # checked in evaluate()
        if failure_costs is None:
            failure_costs = evaluator.failure_costs(final_theta, state.phis)
            check_finite(task.name, "predicted-failure cost", failure_costs, config.rounds)
        wall = previous_seconds + time.perf_counter() - wall_start  # the run, not its views
        from pipeline.views import has_camera, write_run_views

        if config.output.views and has_camera(task):  # what the policy sees, before and after
            # repair; before summary.json, which marks a complete run folder
            theta0 = np.asarray(task.init_theta(keys.init_theta, config.chains))[0]  # chain 0
            write_run_views(run_dir, task, theta0, final_theta, state.phis, failure_costs)
        summary = write_run_outputs(
            run_dir=run_dir, run_id=run_id, config=config, task=task, method=method,
            initial=state.initial, repaired=state.repaired, final_theta=final_theta,
            best_chain=best, phis=state.phis, phi_logdensity=state.phi_logdensity,
            failure_costs=failure_costs, history=state.history, wall_time=wall, tracker=tracker,
            experiment=experiment, resumed_from=first_round - 1 if checkpoint is not None else None,
            timing=timing, git=state.extra.get("git", code),
            git_resumed=code if checkpoint is not None else None,
            step_sizes=step_sizes.summary(state_tunings))
        tracker.log_metrics({**_prefixed("final/initial", state.initial),
                             **_prefixed("final/repaired", state.repaired),
                             "final/wall_time_seconds": wall,
                             "final/predicted_failures": float((failure_costs > task.failure_level).sum())})
        tracker.set_tags({"repair_verdict": summary["repair_verdict"]["verdict"]})
        tracker.log_artifacts(run_dir)
        status = "FINISHED"
        print_summary(console, summary)
        return RunResult(run_id, run_dir, summary, final_theta, state.phis)
    except KeyboardInterrupt:
        status = "KILLED"
        if not checkpointed[0]:  # start-up or the initial evaluation: no RESUME= hint
            raise
        raise Interrupted(run_id, config.task, state.round_index) from None
    finally:
        executor.close()
        try:
            tracker.end(status)
        except Exception as err:  # noqa: BLE001 - never hide the Ctrl-C and its RESUME= hint
            if status != "KILLED":
                raise
            print(f"warning: could not mark MLflow run {tracker.run_id} KILLED ({err}); "
                  f"the checkpoint is intact and --resume marks it RUNNING again", file=sys.stderr)


def _population_metrics(prefix: str, res) -> dict[str, float]:
    return {f"{prefix}/acceptance_rate": float(np.mean(res.acceptance_rate)),
            f"{prefix}/mean_logdensity": float(np.mean(res.logdensity)),
            f"{prefix}/max_logdensity": float(np.max(res.logdensity)),
            f"{prefix}/grad_norm": float(np.mean(res.grad_norm)),
            f"{prefix}/nan_count": float(np.sum(res.nan_count)),
            f"time/{prefix}_compute_seconds": res.compute_seconds,
            f"time/{prefix}_overhead_seconds": res.overhead_seconds}
