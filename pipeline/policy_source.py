"""Where a run's starting policy comes from: the task's initial policy, a finished run's
policy.parquet, or a checked bundle's (config section `policy`)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pipeline.config import ConfigError


def chosen_policy(config, task) -> np.ndarray | None:
    """`(theta_dim,)` of `policy.from_run` / `policy.from_bundle`, or None when neither is set.

    ConfigError names the field when the run or bundle is missing, of another task, or its
    policy has another dimension."""
    from hardware_export.parquet import BundleError, read_policy

    if config.policy.from_run is not None:
        from pipeline.checkpoint import CheckpointError, find_run_dir
        from pipeline.coordinator import runs_root

        try:
            run_dir = find_run_dir(runs_root(config), config.policy.from_run, config.task)
        except CheckpointError as err:
            raise ConfigError(f"policy.from_run: {err}") from None
        path, field = run_dir / "policy.parquet", "policy.from_run"
        if not path.exists():
            raise ConfigError(f"policy.from_run: run {config.policy.from_run} has no policy.parquet "
                              f"({run_dir}): it did not finish")
        try:
            theta, meta = read_policy(path)
        except BundleError as err:
            raise ConfigError(f"policy.from_run: {err}") from None
    elif config.policy.from_bundle is not None:
        from hardware_export.bundle import load_bundle

        field = "policy.from_bundle"
        try:
            bundle = load_bundle(Path(config.policy.from_bundle))
        except (BundleError, OSError) as err:
            raise ConfigError(f"policy.from_bundle: {err}") from None
        theta, meta = bundle.theta, bundle.policy_metadata
    else:
        return None
    source_task = meta.get("radium.task")
    if source_task is not None and source_task != task.name:
        raise ConfigError(f"{field}: that policy is for task {source_task!r}, this run is {task.name!r}")
    theta = np.asarray(theta, np.float32).reshape(-1)
    if theta.shape[0] != task.theta_dim:
        raise ConfigError(f"{field}: that policy has {theta.shape[0]} parameters, {task.name} "
                          f"needs {task.theta_dim}")
    return theta


def starting_thetas(config, task, method, drawn: np.ndarray) -> np.ndarray:
    """The repair population's start `(chains, theta_dim)`: every chain at the chosen policy if one
    is set; for a method that does not repair, every chain at the one policy it attacks (the
    chosen one, else chain 0 of the task's draws); else the task's draws."""
    chosen = chosen_policy(config, task)
    if chosen is None and method.repair:
        return drawn
    policy = chosen if chosen is not None else drawn[0]
    return np.tile(policy[None], (drawn.shape[0], 1)).astype(np.float32)
