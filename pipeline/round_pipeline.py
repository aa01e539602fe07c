"""The RADIUM rounds of one run, pipelined over an executor: repair, predict, evaluate, checkpoint, log.

Round i+1's repair needs only round i's failures, so it is submitted as soon as round i's
prediction is back, and round i is evaluated in a thread while round i+1 runs; round i is
checkpointed and then logged once its evaluation is done, while round i+1's prediction runs.
"""

from __future__ import annotations

import threading
import time
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

import numpy as np

from pipeline.evaluator import PolicyEvaluator, check_finite
from pipeline.executor import ChainExecutor, PopulationResult
from pipeline.progress import RoundDisplay
from pipeline.run_state import RunState
from pipeline.tracking import Tracker
from pipeline.tuning import StepSizes
from radium_core.rounds import ChainTuning, round_schedule


def prefixed(prefix: str, metrics: dict[str, Any]) -> dict[str, float]:
    """`metrics` under `prefix/`, a confidence interval as its two ends."""
    out = {}
    for k, v in metrics.items():
        if k == "failure_rate_ci":
            out[f"{prefix}/failure_rate_ci_low"], out[f"{prefix}/failure_rate_ci_high"] = v
        else:
            out[f"{prefix}/{k}"] = v
    return out


def population_metrics(prefix: str, res: PopulationResult) -> dict[str, float]:
    """A population's round figures for the round's row (means over its chains)."""
    return {f"{prefix}/acceptance_rate": float(np.mean(res.acceptance_rate)),
            f"{prefix}/mean_logdensity": float(np.mean(res.logdensity)),
            f"{prefix}/max_logdensity": float(np.max(res.logdensity)),
            f"{prefix}/grad_norm": float(np.mean(res.grad_norm)),
            f"{prefix}/nan_count": float(np.sum(res.nan_count)),
            f"time/{prefix}_compute_seconds": res.compute_seconds,
            f"time/{prefix}_overhead_seconds": res.overhead_seconds}


@dataclass
class RoundEvaluation:
    """Round i's figures of its best policy."""

    metrics: dict[str, float]
    repaired: dict[str, Any] | None  # its test-set statistics, on a round with a test evaluation
    failure_costs: np.ndarray  # (chains,) its cost on each of the round's predicted failures


@dataclass
class UnfinishedRound:
    """A round whose chains are done, waiting for its evaluation to be checkpointed and logged."""

    index: int
    thetas: np.ndarray
    phis: np.ndarray
    theta_logdensity: np.ndarray
    phi_logdensity: np.ndarray
    best_chain: int
    tunings: dict[str, ChainTuning]  # each population's step sizes after the round
    metrics: dict[str, float]
    evaluation: Future  # of RoundEvaluation


class RoundPipeline:
    """Runs rounds first_round..rounds of `state` through `executor`, finishing each in order."""

    def __init__(self, state: RunState, executor: ChainExecutor, evaluator: PolicyEvaluator,
                 tracker: Tracker, display: RoundDisplay, step_sizes: StepSizes,
                 test_phis: np.ndarray):
        self.state, self.executor, self.evaluator = state, executor, evaluator
        self.tracker, self.display, self.step_sizes = tracker, display, step_sizes
        self.test_phis = test_phis
        self.tunings = dict(state.tunings)  # the step sizes the next submitted round starts from
        # in-process kernels + a task whose cost calls LAPACK: no overlap (see blocks_xla_pool)
        self.serial_evaluation = state.config.executor == "local" and evaluator.blocks_xla_pool
        self.last_failure_costs: np.ndarray | None = None  # the last finished round's
        self._evaluations = ThreadPoolExecutor(max_workers=1, thread_name_prefix="radium-eval")
        self._last_finish = time.perf_counter()

    def close(self) -> None:
        self._evaluations.shutdown(wait=False, cancel_futures=True)

    def schedule(self, i: int) -> tuple[float, bool, bool]:
        """Round i's tau and whether its repair and its prediction are stochastic."""
        config = self.state.config
        sched = round_schedule(self.state.method, i, config.rounds, config.quench_rounds,
                               config.tempering_alpha)
        return float(sched.tau), bool(sched.repair_stochastic), bool(sched.predict_stochastic)

    def submit(self, population: str, i: int, others: np.ndarray):
        """Start round i of `population` against `others`; the executor's handle."""
        tau, repair_noise, predict_noise = self.schedule(i)
        noise = repair_noise if population == "repair" else predict_noise
        return self.executor.submit(population, i, tau, noise, others, self.tunings[population],
                                    self.step_sizes.adapts(population, i))

    def _take(self, population: str, i: int, res: PopulationResult) -> dict[str, float]:
        """Keep round i's step sizes for round i + 1; their figures for the round's row."""
        self.tunings[population] = self.step_sizes.after_round(population, i, res.tuning)
        return {f"{population}/step_size": float(np.exp(np.mean(np.log(res.tuning.step_size)))),
                f"{population}/metropolis_probability": float(np.mean(res.metropolis_probability))}

    def evaluate(self, i: int, thetas: np.ndarray, phis: np.ndarray, best: int) -> RoundEvaluation:
        """Round i's figures of its best policy (runs in a thread, next to round i+1)."""
        eval_start = time.perf_counter()
        config, task, evaluator = self.state.config, self.state.task, self.evaluator
        # a method that does not repair keeps the initial policy: its test figures stand
        with_test = self.state.method.repair and (i % config.evaluation.test_every == 0
                                                  or i == config.rounds)
        if with_test:
            failure_costs, test_costs = evaluator.costs(thetas[best], phis, self.test_phis)
        else:
            failure_costs = evaluator.failure_costs(thetas[best], phis)
        check_finite(task.name, "predicted-failure cost", failure_costs, i)
        out = prefixed("predicted", evaluator.statistics(failure_costs, "failure"))
        repaired = None
        if with_test:
            check_finite(task.name, "test-set cost", test_costs, i)
            repaired = evaluator.statistics(test_costs, "test")
            out.update(prefixed("test", repaired))
        out["time/evaluation_seconds"] = time.perf_counter() - eval_start
        return RoundEvaluation(out, repaired, failure_costs)

    def finish(self, done: UnfinishedRound) -> None:
        """Round `done` is complete: take its state, checkpoint it, then log and show it."""
        evaluation = done.evaluation.result()
        self.last_failure_costs = evaluation.failure_costs
        m = done.metrics
        m.update(evaluation.metrics)
        state = self.state.checkpoint
        state.thetas, state.phis = done.thetas, done.phis
        state.theta_logdensity, state.phi_logdensity = done.theta_logdensity, done.phi_logdensity
        state.best_chain = done.best_chain
        self.state.tunings.update(done.tunings)
        if evaluation.repaired is not None:
            state.repaired = evaluation.repaired
        m["best_chain"] = state.best_chain
        m["faults/actor_restarts"] = float(self.executor.restarts)
        now = time.perf_counter()
        m["time/round_seconds"], self._last_finish = now - self._last_finish, now
        state.history.append({"round": done.index, **m})
        self.state.save(done.index, self.executor.restarts)  # a round in MLflow is a round on disk
        self.tracker.log_metrics(m, step=done.index)
        self.display.round_done(done.index, m)

    def run(self, first_round: int, interrupted: threading.Event) -> None:
        """Rounds first_round..rounds, each finished (checkpointed, logged) before this returns."""
        config, method, task = self.state.config, self.state.method, self.state.task
        state = self.state.checkpoint
        thetas, phis = state.thetas, state.phis
        theta_logdensity, phi_logdensity = state.theta_logdensity, state.phi_logdensity
        self._last_finish = time.perf_counter()
        pending = (self.submit("repair", first_round, state.phis)
                   if method.repair and first_round <= config.rounds else None)
        unfinished: UnfinishedRound | None = None
        for i in range(first_round, config.rounds + 1):
            if interrupted.is_set():
                raise KeyboardInterrupt
            tau, repair_noise, predict_noise = self.schedule(i)
            m: dict[str, float] = {"tau": tau, "repair/noise": float(repair_noise),
                                   "predict/noise": float(predict_noise)}
            if method.repair:
                res = self.executor.result(pending)
                pending = None
                check_finite(task.name, "repair log-density", res.logdensity, i)
                thetas, theta_logdensity = res.positions, res.logdensity
                m.update(population_metrics("repair", res), **self._take("repair", i, res))
            # round i's prediction is in flight while round i-1 is checkpointed and logged
            predicting = self.submit("predict", i, thetas) if method.predict else None
            if unfinished is not None:
                self.finish(unfinished)
                unfinished = None
            if method.predict:
                res = self.executor.result(predicting)
                check_finite(task.name, "failure log-density", res.logdensity, i)
                phis, phi_logdensity = res.positions, res.logdensity
                m.update(population_metrics("predict", res), **self._take("predict", i, res))
            best = int(np.argmax(theta_logdensity)) if method.repair else 0
            if self.serial_evaluation:  # finished before the next kernel is in flight
                evaluation = Future()
                evaluation.set_result(self.evaluate(i, thetas, phis, best))
            if method.repair and i < config.rounds:
                pending = self.submit("repair", i + 1, phis)
            if not self.serial_evaluation:
                evaluation = self._evaluations.submit(self.evaluate, i, thetas, phis, best)
            unfinished = UnfinishedRound(i, thetas, phis, theta_logdensity, phi_logdensity, best,
                                         dict(self.tunings), m, evaluation)
        if unfinished is not None:
            self.finish(unfinished)
        if interrupted.is_set():
            raise KeyboardInterrupt

    def final_failure_costs(self) -> np.ndarray:
        """The final policy's costs on the final failures: the last round's evaluation, or (a
        resumed run whose rounds were all done before its interruption) evaluated now."""
        if self.last_failure_costs is not None:  # checked in evaluate()
            return self.last_failure_costs
        state = self.state.checkpoint
        failure_costs = self.evaluator.failure_costs(state.thetas[state.best_chain], state.phis)
        check_finite(self.state.task.name, "predicted-failure cost", failure_costs,
                     self.state.config.rounds)
        return failure_costs
