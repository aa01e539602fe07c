"""The run folder runs/<task>/<run_id>/: summary.json, policy.parquet, failures.parquet, rounds.csv.

Every file is written to a temporary sibling and renamed, and summary.json goes last, so a
folder with a summary is a complete run.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from envs.policies.conv_passes import conv_passes
from hardware_export.atomic import atomic_path, write_json
from hardware_export.parquet import write_failure_set, write_policy
from hardware_export.provenance import git_revision, versions
from pipeline.executor import single_machine_advice
from pipeline.run_state import RunOutcome, RunState
from pipeline.tracking import Tracker, experiment_name
from radium_core.evaluation import repair_verdict

# What the failure set's counts are, for a reader of summary.json who compares them with the
# test-set failure rate.
FAILURE_SET_MEANING = (
    "size: the prediction chains' final environments, sampled to make the final policy fail "
    "(each a likely failure, weighted by the prior); failures: how many of them do make it fail "
    "(J > failure_level). This is a search for failure modes, not a failure rate: the share of "
    "prior environments the policy fails on is repaired.failure_rate, measured on the i.i.d. "
    "test set. A failure count of 0 means the search found no remaining failure of the final "
    "policy, which can still fail on rare test environments.")


# What summary.json's policy_distance is, for a user choosing theta_prior.relative_scale.
POLICY_DISTANCE_MEANING = (
    "relative_to_theta0: ||theta - theta0|| / ||theta0|| of the repaired policy, theta0 the trained "
    "policy the repair starts near. A draw from the default Gaussian prior alone is "
    "theta_prior.relative_scale away in this measure, so a repair that ends well inside it was held "
    "by the prior and the data, one near or beyond it may want a smaller relative_scale.")


def policy_distance(task, final_theta: np.ndarray) -> dict[str, Any] | None:
    """How far the repaired policy moved from the trained one; None for a task without one."""
    if task.theta_center is None:
        return None
    center = np.asarray(task.theta_center, np.float64)
    moved = np.linalg.norm(np.asarray(final_theta, np.float64) - center) / np.linalg.norm(center)
    return {"relative_to_theta0": float(moved), "meaning": POLICY_DISTANCE_MEANING}


def _mean_pairwise_distance(x: np.ndarray) -> float:
    if x.shape[0] < 2:
        return 0.0
    d = np.sqrt(((x[:, None, :] - x[None, :, :]) ** 2).sum(-1))
    return float(d[np.triu_indices(x.shape[0], 1)].mean())


def write_run_outputs(state: RunState, outcome: RunOutcome, tracker: Tracker) -> dict[str, Any]:
    """The run folder's files for the finished run `state` (its final checkpoint) with `outcome`;
    returns the summary, which names the MLflow run `tracker` logs to."""
    import pandas as pd

    config, task, method, checkpoint = state.config, state.task, state.method, state.checkpoint
    run_dir, run_id = state.run_dir, state.run_id
    initial, repaired, phis = checkpoint.initial, checkpoint.repaired, checkpoint.phis
    best_chain, failure_costs = checkpoint.best_chain, outcome.failure_costs
    run_dir.mkdir(parents=True, exist_ok=True)
    provenance = {"task": task.name, "run_id": run_id, "method": config.method,
                  "seed": config.seed, "git": outcome.git or git_revision() or "unknown"}
    write_policy(run_dir / "policy.parquet", outcome.final_theta, task.theta_blocks,
                 {**provenance, "chain": best_chain, "test_metrics": repaired})
    phi_logdensity = checkpoint.phi_logdensity
    if not method.predict:  # the failures are prior draws: no failure log-density was computed
        phi_logdensity = np.full(phis.shape[0], np.nan, np.float32)
    write_failure_set(run_dir / "failures.parquet", phis, failure_costs, phi_logdensity,
                      task.failure_level, task.phi_blocks, provenance)
    with atomic_path(run_dir / "rounds.csv") as tmp:
        pd.DataFrame(checkpoint.history).to_csv(tmp, index=False)
    summary = {
        "run_id": run_id, "task": task.name, "method": config.method, "seed": config.seed,
        "executor": config.executor, "failure_level": task.failure_level,
        "wall_time_seconds": outcome.wall_time, "run_dir": str(run_dir),
        "resumed_from_round": outcome.resumed_from, "timing": outcome.timing,
        "initial": initial, "repaired": repaired, "final_policy_chain": best_chain,
        "policy_distance": policy_distance(task, outcome.final_theta),
        "repair_verdict": (repair_verdict(initial, repaired) if method.repair else
                           {"verdict": "not_run", "initial_failure_rate": initial["failure_rate"],
                            "repaired_failure_rate": initial["failure_rate"],
                            "rule": f"method {config.method} predicts failures of a fixed policy and "
                                    "runs no repair: the policy and its test figures are the initial ones"}),
        "failure_set": {"size": int(phis.shape[0]),
                        "failures": int((failure_costs > task.failure_level).sum()),
                        "mean_cost": float(np.mean(failure_costs)),
                        "mean_pairwise_distance": _mean_pairwise_distance(phis),
                        "meaning": FAILURE_SET_MEANING},
        "step_sizes": outcome.step_sizes,
        "executor_advice": single_machine_advice(config.executor, outcome.timing["executor_startup"]),
        "config": config.to_dict(), "method_flags": method._asdict(),
        "mlflow": {"tracking_uri": tracker.uri, "experiment": experiment_name(config),
                   "experiment_id": tracker.experiment_id, "run_id": tracker.run_id},
        "versions": versions(), "conv_passes": conv_passes(), "git": provenance["git"], "git_resumed": outcome.git_resumed,
        "files": ["policy.parquet", "failures.parquet", "rounds.csv", "checkpoint.npz", "summary.json"],
    }
    write_json(run_dir / "summary.json", summary)
    return summary
