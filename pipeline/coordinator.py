"""The coordinator: sets a run up, runs its rounds (pipeline.round_pipeline), then writes and logs it.

The run id, folder, checkpoint and MLflow run exist before anything compiles, so a run stopped at
any point can be resumed. It is the only writer of MLflow and of the run folder; the round loop
lives in `pipeline.round_pipeline`, the evaluation kernels in `pipeline.evaluator`.
"""

from __future__ import annotations

import contextlib
import secrets
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from rich.console import Console

from envs import make_task
from hardware_export import provenance
from pipeline.checkpoint import Checkpoint, RunRecord
from pipeline.config import ExperimentConfig, config_from_dict
from pipeline.evaluator import PolicyEvaluator, check_finite
from pipeline.executor import ChainExecutor, make_executor, prepare_executor
from pipeline.interrupts import Interrupted, interrupt_guard
from pipeline.outputs import write_run_outputs
from pipeline.policy_source import starting_thetas
from pipeline.progress import RoundDisplay, print_summary
from pipeline.resume import (ResumeError, find_record, parsed_overrides, parts_to_run, runs_root_of,
                             with_overrides)
from pipeline.round_pipeline import RoundPipeline, prefixed
from pipeline.run_state import BEFORE_ROUND_0, RunOutcome, RunState, run_dir_for, runs_root
from pipeline.runtime import configure_jax
from pipeline.tracking import Tracker, experiment_name, make_tracker
from pipeline.tuning import (KernelOptions, StepSizes, kernel_options, prior_weight, target_acceptance,
                             tuning_from_json)
from pipeline import views
from radium_core.keys import init_keys
from radium_core.methods import get_method
from radium_core.rounds import RoundSettings

__all__ = ["RunResult", "new_run_id", "resume_experiment", "round_settings", "run_dir_for",
           "run_experiment", "runs_root"]

# Fields a resumed run may change: where and how it runs, never what it computes.
RESUME_OVERRIDABLE = ("executor", "ray.", "output.progress", "output.export_bundle", "output.views",
                      "output.runs_dir", "tracking.uri", "tracking.enabled")


@dataclass
class RunResult:
    run_id: str
    run_dir: Path
    summary: dict[str, Any]
    final_theta: np.ndarray  # (theta_dim,)
    final_phis: np.ndarray  # (chains, phi_dim)


def new_run_id() -> str:
    return f"{time.strftime('%Y%m%d-%H%M%S')}-{secrets.token_hex(3)}"


def round_settings(config: ExperimentConfig, options=None) -> dict[str, RoundSettings]:
    """Each population's RoundSettings; `options` (pipeline.tuning.kernel_options) sets the
    repair prior's weight (the Gaussian prior's relative scale enters there), and the method's
    kernel sets the acceptance rate an adapted step steers toward (pipeline.tuning)."""
    options = options or {}
    method = get_method(config.method)

    def make(name, section):
        step = section.initial_step_size if section.step_size == "auto" else section.step_size
        weight = prior_weight(config, options.get(name, KernelOptions()), section.prior_weight)
        return RoundSettings(steps_per_round=config.steps_per_round, step_size=step,
                             grad_clip=section.grad_clip, potential_scale=section.potential_scale,
                             prior_weight=weight,
                             perturbation_stddev=config.l2c.perturbation_stddev,
                             baseline_update_rate=config.l2c.baseline_update_rate,
                             target_acceptance=target_acceptance(method, section.target_acceptance))

    return {"repair": make("repair", config.repair), "predict": make("predict", config.predict)}


def resume_experiment(run_id: str, overrides: tuple[str, ...] | list[str] = (), task: str | None = None,
                      console=None, tracker: Tracker | None = None) -> RunResult:
    """Continue run `run_id` from its last checkpointed round, into the same MLflow run.

    The config is the run's own (its record's plan); only where it runs may be overridden
    (RESUME_OVERRIDABLE), so the result equals that of an uninterrupted run. A run stopped
    before its initial evaluation starts over from round 0, with the same id and MLflow run.
    """
    record = RunRecord.load(find_record("run", run_id, runs_root_of(overrides), task))
    if record.header.status == "finished":
        raise ResumeError(f"resume: run {run_id} already finished ({record.run_dir / 'summary.json'})")
    config = config_from_dict(with_overrides("run", record.header.plan, parsed_overrides(overrides),
                                             RESUME_OVERRIDABLE))
    return run_experiment(config, run_id=run_id, console=console, checkpoint=record.checkpoint,
                          tracker=tracker)


def _open_run(config: ExperimentConfig, task, method, run_id: str | None,
              checkpoint: Checkpoint | None, step_sizes: StepSizes, session_start: float) -> RunState:
    """The run's state, from `checkpoint` or new; a new run's (or one that starts over from round
    0) is checkpointed at once, before anything compiles, so that a kill leaves it resumable."""
    if checkpoint is not None and not checkpoint.extra.get(BEFORE_ROUND_0, False):
        tunings = ({name: tuning_from_json(data) for name, data in checkpoint.extra["tuning"].items()}
                   if "tuning" in checkpoint.extra else
                   {name: step_sizes.initial(name) for name in ("repair", "predict")})
        checkpoint.config = config.to_dict()
        return RunState(config, task, method, run_dir_for(config, checkpoint.run_id), checkpoint,
                        tunings, checkpoint.elapsed_seconds, session_start)
    keys = init_keys(config.seed)
    run_id = checkpoint.run_id if checkpoint is not None else (run_id or new_run_id())
    started = Checkpoint(
        round_index=0, best_chain=0, initial={}, repaired={}, history=[],
        config=config.to_dict(), run_id=run_id,
        thetas=starting_thetas(config, task, method,
                               np.asarray(task.init_theta(keys.init_theta, config.chains), np.float32)),
        phis=np.asarray(task.sample_phi(keys.init_phi, config.chains), np.float32),
        theta_logdensity=np.full(config.chains, -np.inf, np.float32),
        phi_logdensity=np.full(config.chains, -np.inf, np.float32),
        # the code the run started with, read before any round (commits made meanwhile are not)
        extra={"git": (checkpoint.extra.get("git") if checkpoint is not None else None)
               or provenance.git_revision() or "unknown"},
        mlflow_run_id=checkpoint.mlflow_run_id if checkpoint is not None else None)
    state = RunState(config, task, method, run_dir_for(config, run_id), started,
                     {name: step_sizes.initial(name) for name in ("repair", "predict")},
                     checkpoint.elapsed_seconds if checkpoint is not None else 0.0, session_start)
    state.save_before_round_0()
    return state


def _run_params(state: RunState) -> dict[str, Any]:
    """What MLflow gets as the run's params: its config, the task's sizes, the method's flags."""
    config, task, method = state.config, state.task, state.method
    return {**config.flat_params(), "task.theta_dim": task.theta_dim,
            "task.phi_dim": task.phi_dim, "task.failure_level": task.failure_level,
            **{f"method.{k}": v for k, v in method._asdict().items()},
            "sample_budget": config.rounds * config.steps_per_round * config.chains}


def _end_tracker(tracker: Tracker, status: str) -> None:
    """End the MLflow run; after a Ctrl-C a failure to do so is a warning, never hiding the hint."""
    try:
        tracker.end(status)
    except Exception as err:  # noqa: BLE001 - never hide the Ctrl-C and its RESUME= hint
        if status != "KILLED":
            raise
        print(f"warning: could not mark MLflow run {tracker.run_id} KILLED ({err}); "
              f"the checkpoint is intact and --resume marks it RUNNING again", file=sys.stderr)


def _start_tracking(state: RunState, tracker: Tracker | None,
                    resumed: bool) -> tuple[Tracker, bool]:
    """The run's tracker (the given one, or its MLflow run: new, or the one its checkpoint names)
    with the run's params logged where they are not yet; and whether it records the whole run."""
    config, starts_over = state.config, state.before_round_0
    # a run that starts over logged its params into the MLflow run its checkpoint names
    new_mlflow_run = not resumed or (starts_over and state.checkpoint.mlflow_run_id is None)
    tracker = tracker or make_tracker(
        config.tracking.enabled, config.tracking.uri, experiment_name(config), state.run_id,
        tags={"task": config.task, "method": config.method, "seed": str(config.seed),
              "radium.run_id": state.run_id, "executor": config.executor},
        resume_run_id=None if new_mlflow_run else state.checkpoint.mlflow_run_id)
    state.checkpoint.mlflow_run_id = tracker.run_id
    if starts_over:
        state.save_before_round_0()  # now naming its MLflow run
    # a sweep cell's recorder starts empty even when the cell resumes: it must record all of it
    record_all = new_mlflow_run or tracker.starts_empty
    if record_all:
        tracker.log_params(_run_params(state))
    if resumed:
        tracker.set_tags({"resumed_from_round": str(state.checkpoint.round_index),
                          "executor": config.executor})
    return tracker, record_all


def run_experiment(config: ExperimentConfig, run_id: str | None = None, console=None,
                   checkpoint: Checkpoint | None = None, tracker: Tracker | None = None) -> RunResult:
    """Run one experiment end to end and write runs/<task>/<run_id>/ (checkpointed every round).

    With `checkpoint` (pipeline.checkpoint.Checkpoint, see resume_experiment) the run continues
    after the checkpoint's round instead of starting over. `tracker` replaces the MLflow tracker
    the config asks for (a sweep cell records its calls and the sweep's driver replays them).
    """
    wall_start = time.perf_counter()
    prepare_executor(config.executor, config.ray)  # executor=ray: ray.init before any JAX op
    configure_jax()
    console = console or Console(stderr=True)
    task = make_task(config.task)
    method = get_method(config.method)._replace(quench_dps_only=config.quench_dps_only)
    step_sizes = StepSizes(config, method)
    options = kernel_options(config, task)  # a prior the task cannot have stops before the run exists
    resumed = checkpoint is not None
    # until the run's first checkpoint a Ctrl-C leaves nothing to resume: a plain KeyboardInterrupt
    state = _open_run(config, task, method, run_id, checkpoint, step_sizes, wall_start)
    parts = parts_to_run(state.record)  # "0": no initial evaluation yet, the run begins there
    starts_over, first_round = "0" in parts.to_run, next(
        (int(p) for p in parts.to_run if p != "0"), config.rounds + 1)
    code = provenance.git_revision() or "unknown"  # the code this process runs, read before any round
    status, executor = "FAILED", None
    try:
        tracker, record_all = _start_tracking(state, tracker, resumed)
        keys = init_keys(config.seed)
        test_phis = np.asarray(task.sample_phi(keys.test_set, config.evaluation.test_set_size),
                               np.float32)
        failures_only_rounds = not method.repair or any(
            i % config.evaluation.test_every and i != config.rounds
            for i in range(first_round, config.rounds + 1))
        evaluator = PolicyEvaluator(task, config.chains, test_phis.shape[0],  # compiles in background
                                    config.evaluation.batch_size, failures_only_rounds,
                                    config.evaluation.workers)
        executor = make_executor(config.executor, task, method, round_settings(config, options),
                                 config.seed, ray_config=config.ray, options=options)
        state_round = state.checkpoint.round_index
        executor.set_populations(state.checkpoint.thetas, state.checkpoint.phis, state_round=state_round)
        startup = {k: v for k, v in executor.startup.items() if isinstance(v, (int, float))}
        tracker.log_metrics({f"time/startup/{k}": v for k, v in startup.items()}, step=state_round)
        if starts_over:
            _evaluate_initial_policy(state, evaluator, test_phis, executor, tracker)
        else:
            _log_unlogged_rounds(state, tracker, record_all)
        with contextlib.ExitStack() as stack:
            interrupted = stack.enter_context(interrupt_guard())
            display = stack.enter_context(RoundDisplay(
                config.rounds, f"{config.task}/{config.method}", enabled=config.output.progress,
                console=console, first_round=first_round))
            rounds = RoundPipeline(state, executor, evaluator, tracker, display, step_sizes, test_phis)
            stack.callback(rounds.close)
            loop_start = time.perf_counter()
            rounds.run(first_round, interrupted)
        timing = {"setup_seconds": loop_start - wall_start,
                  "round_loop_seconds": time.perf_counter() - loop_start,
                  "evaluation_overlaps_kernels": not rounds.serial_evaluation,
                  "executor_startup": startup}
        outcome = _finalize(state, rounds, keys, timing, step_sizes,
                            git=state.checkpoint.extra.get("git", code),
                            resumed_from=first_round - 1 if resumed else None,
                            git_resumed=code if resumed else None)
        summary = write_run_outputs(state, outcome, tracker)
        _log_final(state, outcome, summary, tracker)
        status = "FINISHED"
        print_summary(console, summary)
        return RunResult(state.run_id, state.run_dir, summary, outcome.final_theta,
                         state.checkpoint.phis)
    except KeyboardInterrupt:
        status = "KILLED"
        raise Interrupted(state.run_id, config.task, state.checkpoint.round_index) from None
    finally:
        if executor is not None:
            executor.close()
        if tracker is not None:
            _end_tracker(tracker, status)


def _evaluate_initial_policy(state: RunState, evaluator: PolicyEvaluator, test_phis: np.ndarray,
                             executor: ChainExecutor, tracker: Tracker) -> None:
    """Round 0: the initial policy's test figures, checkpointed, then logged."""
    checkpoint = state.checkpoint
    _, initial_costs = evaluator.costs(checkpoint.thetas[0], checkpoint.phis, test_phis)
    check_finite(state.task.name, "test-set cost of the initial policy", initial_costs, 0)
    checkpoint.initial = checkpoint.repaired = evaluator.statistics(initial_costs, "test")
    state.save(0, executor.restarts)
    tracker.log_metrics(prefixed("test", checkpoint.initial), step=0)


def _log_unlogged_rounds(state: RunState, tracker: Tracker, record_all: bool) -> None:
    """A resumed run's rounds that were checkpointed but not logged before the interruption (all
    of them, and round 0's test figures, into a tracker that starts empty)."""
    checkpoint = state.checkpoint
    if record_all:
        tracker.log_metrics(prefixed("test", checkpoint.initial), step=0)
    logged = tracker.last_step("tau")
    for row in checkpoint.history:
        if row["round"] > logged:
            tracker.log_metrics({k: v for k, v in row.items() if k != "round"}, step=row["round"])


def _finalize(state: RunState, rounds: RoundPipeline, keys, timing: dict[str, Any],
              step_sizes: StepSizes, git: str, resumed_from: int | None,
              git_resumed: str | None) -> RunOutcome:
    """The finished run's outcome, and its views (before summary.json, which marks a complete
    run folder: a view that fails leaves a run that resumes)."""
    config, task, checkpoint = state.config, state.task, state.checkpoint
    final_theta = checkpoint.thetas[checkpoint.best_chain]
    failure_costs = rounds.final_failure_costs()
    wall = state.elapsed_seconds()  # the run, not its views
    if config.output.views and views.has_camera(task):  # what the policy sees, before and after repair
        theta0 = np.asarray(task.init_theta(keys.init_theta, config.chains))[0]  # chain 0
        views.write_run_views(state.run_dir, task, theta0, final_theta, checkpoint.phis, failure_costs)
    return RunOutcome(final_theta=final_theta, failure_costs=failure_costs, wall_time=wall,
                      timing=timing, step_sizes=step_sizes.summary(state.tunings, checkpoint.history), git=git,
                      resumed_from=resumed_from, git_resumed=git_resumed)


def _log_final(state: RunState, outcome: RunOutcome, summary: dict[str, Any],
               tracker: Tracker) -> None:
    """The run's final figures, verdict and folder, into its MLflow run."""
    checkpoint = state.checkpoint
    tracker.log_metrics({**prefixed("final/initial", checkpoint.initial),
                         **prefixed("final/repaired", checkpoint.repaired),
                         "final/wall_time_seconds": outcome.wall_time,
                         "final/predicted_failures":
                             float((outcome.failure_costs > state.task.failure_level).sum())})
    tracker.set_tags({"repair_verdict": summary["repair_verdict"]["verdict"]})
    tracker.log_artifacts(state.run_dir)
