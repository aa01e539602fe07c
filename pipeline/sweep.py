"""`make sweep`: a method x seed grid run as concurrent Ray tasks, tracked as one parent MLflow run.

Each cell is one ordinary experiment (executor=local inside one Ray worker process, XLA on one
thread), so a 2-core laptop runs two cells at a time and a cluster as many as
it has CPUs. A cell records what it would log (tracking.RecordingTracker) and returns it with its
summary and the Ray node it ran on (cells.csv's node_id); the driver alone writes MLflow: one
parent run for the sweep and a nested run per cell, and a table of the test metrics (mean and std
over seeds, per method) to the parent run and to runs/<task>/sweep-<id>/results.csv (rewritten
after every finished cell, so a stopped sweep keeps the table of its finished cells). A cell
whose worker dies is retried by Ray and resumes from its own checkpoint. `--resume <sweep_id>`
continues a stopped sweep: finished cells are kept (a finished cell the driver had not logged yet
left its record in <sweep dir>/unlogged/; one stopped before it could, finishes again from its
final checkpoint), the others continue from their checkpoints or start, into the same parent run
and table.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from pipeline.config import METHOD_NAMES, ConfigError, ExperimentConfig, load_config
from pipeline.resume import read_record
from pipeline.tracking import experiment_name

TABLE_METRICS = ("failure_rate", "mean_cost", "p99_cost", "max_cost")
PENDING_RECORDS = "unlogged"  # <sweep dir>/unlogged/<cell run id>.json: a finished cell's MLflow
# data, kept until the driver has logged it (a sweep resumed after Ctrl-C logs what is left here)


@dataclass
class SweepResult:
    sweep_id: str
    sweep_dir: Path
    cells: list[dict[str, Any]]  # one row per (method, seed)
    table: list[dict[str, Any]]  # one row per method: mean / std over seeds
    parent_run_id: str | None


def parse_list(name: str, text: str, allowed: Sequence[str] | None = None, kind=str) -> list:
    """'a,b,c' -> ['a', 'b', 'c'], checked against `allowed` (or converted with `kind`)."""
    items = [t.strip() for t in str(text).split(",") if t.strip()]
    if not items:
        raise ConfigError(f"{name} must be a comma-separated list, got {text!r}")
    out = []
    for item in items:
        if allowed is not None and item not in allowed:
            raise ConfigError(f"{name}: {item!r} is not one of {', '.join(allowed)}")
        try:
            out.append(kind(item))
        except ValueError:
            raise ConfigError(f"{name}: {item!r} is not a {kind.__name__}") from None
    if len(set(out)) != len(out):
        raise ConfigError(f"{name} lists an entry twice: {text!r}")
    return out


def cell_configs(task: str, methods: Sequence[str], seeds: Sequence[int],
                 overrides: Sequence[str] = ()) -> list[ExperimentConfig]:
    """Every cell's validated config (all checked before any work starts)."""
    return [load_config(task, [*overrides, f"method={m}", f"seed={s}", "executor=local",
                               "output.progress=false"])
            for m in methods for s in seeds]


def _run_cell(config_dict: dict, run_id: str, record_file: str | None = None) -> dict:
    """One cell, inside a Ray worker: run (or resume, after a retry) and return plain data, with
    the Ray node it ran on."""
    import ray

    from hardware_export.atomic import write_json
    from pipeline.checkpoint import CHECKPOINT_FILE
    from pipeline.config import config_from_dict
    from pipeline.coordinator import resume_experiment, run_dir_for, run_experiment
    from pipeline.runtime import configure_jax
    from pipeline.tracking import RecordingTracker

    configure_jax()
    config = config_from_dict(config_dict)
    recorder = RecordingTracker()
    run_dir = run_dir_for(config, run_id)
    from rich.console import Console

    quiet = Console(stderr=True, quiet=True)
    if (run_dir / CHECKPOINT_FILE).exists() and not (run_dir / "summary.json").exists():
        result = resume_experiment(run_id, [f"output.runs_dir={config.output.runs_dir}"],  # a retried cell
                                   task=config.task, console=quiet, tracker=recorder)
    else:
        result = run_experiment(config, run_id=run_id, console=quiet, tracker=recorder)
    if record_file:  # for a driver that may be gone by now
        write_json(Path(record_file), recorder.to_dict())
    return {"summary": result.summary, "record": recorder,
            "node_id": ray.get_runtime_context().get_node_id()}


def _log_cell(config: ExperimentConfig, run_id: str, summary: dict[str, Any], record,
              parent_run_id: str, sweep_id: str, record_file: Path) -> None:
    """The driver's part of a finished cell: its nested MLflow run (the cell's recorded params,
    metrics and artifacts replayed), and summary.json saying where that run is."""
    from hardware_export.atomic import write_json
    from pipeline.tracking import MlflowTracker

    experiment = experiment_name(config)
    child = MlflowTracker(config.tracking.uri, experiment, run_id,
                          tags={"task": config.task, "method": config.method,
                                "seed": str(config.seed), "radium.run_id": run_id,
                                "radium.sweep_id": sweep_id, "executor": "local"},
                          parent_run_id=parent_run_id)
    summary["mlflow"] = {"tracking_uri": child.uri, "experiment": experiment,
                         "experiment_id": child.experiment_id, "run_id": child.run_id,
                         "parent_run_id": parent_run_id}
    run_dir = Path(summary["run_dir"])
    write_json(run_dir / "summary.json", summary)
    record.replay(child)
    record_file.unlink(missing_ok=True)


def _finished_cell(config: ExperimentConfig, run_id: str, parent_run_id: str | None,
                   sweep_id: str, record_file: Path, console) -> dict[str, Any] | None:
    """A resumed sweep's cell that finished before the interruption: its summary (logged to
    MLflow now from the record it left if the driver had not), or None if it has to run (again:
    a cell stopped between its summary and its record re-runs its last round's bookkeeping from
    its final checkpoint, no round again, to record it)."""
    from pipeline.coordinator import run_dir_for
    from pipeline.tracking import RecordingTracker

    run_dir = run_dir_for(config, run_id)
    if not (run_dir / "summary.json").exists():
        return None
    summary = json.loads((run_dir / "summary.json").read_text())
    if parent_run_id and (summary.get("mlflow") or {}).get("parent_run_id") != parent_run_id:
        if not record_file.exists():
            console.print(f"{run_id} was stopped after its last round but before it saved its "
                          f"MLflow record: it finishes again from its final checkpoint",
                          highlight=False)
            (run_dir / "summary.json").unlink()
            return None
        record = RecordingTracker.from_dict(json.loads(record_file.read_text()))
        _log_cell(config, run_id, summary, record, parent_run_id, sweep_id, record_file)
    return summary


def load_sweep_record(task: str, sweep_id: str, runs_dir: str | None = None) -> dict[str, Any]:
    """sweep.json of <runs_dir, default runs>/<task>/<sweep_id>/ (what `--resume` continues), checked."""
    from pipeline.coordinator import run_dir_for

    where = [f"output.runs_dir={runs_dir}"] if runs_dir else []
    path = run_dir_for(load_config(task, where), sweep_id) / "sweep.json"
    record = read_record(path, f"--resume: no sweep {sweep_id!r} of task {task}: {path} does not exist")
    if record.get("task") != task:
        raise ConfigError(f"--resume: sweep {sweep_id} is of task {record.get('task')!r}, not {task!r}")
    return record


def cell_row(config: ExperimentConfig, run_id: str, summary: dict[str, Any]) -> dict[str, Any]:
    """One line of cells.csv: a finished cell's identity and test metrics, from its summary."""
    from radium_core.evaluation import repair_verdict

    verdict = summary.get("repair_verdict") or repair_verdict(summary["initial"], summary["repaired"])
    return {"method": config.method, "seed": config.seed, "run_id": run_id,
            "repair_verdict": verdict["verdict"],
            "mlflow_run_id": (summary.get("mlflow") or {}).get("run_id"),
            "wall_time_seconds": summary["wall_time_seconds"],
            "predicted_failures": summary["failure_set"]["failures"],
            "failure_mean_pairwise_distance": summary["failure_set"]["mean_pairwise_distance"],
            **{f"initial_{k}": summary["initial"][k] for k in TABLE_METRICS},
            **{f"test_{k}": summary["repaired"][k] for k in TABLE_METRICS}}


def run_sweep(task: str, methods: Sequence[str], seeds: Sequence[int],
              overrides: Sequence[str] = (), address: str | None = None, console=None,
              tags: dict[str, str] | None = None, resume: str | None = None,
              sweep_id: str | None = None, resume_runs_dir: str | None = None) -> SweepResult:
    """Run the grid; `tags` go on the parent MLflow run (a study names itself there); sweep_id:
    the new sweep's id (default: a fresh one; a study names it first, to resume it later).

    resume: the id of an interrupted sweep of `task`. Its own grid and overrides run (the
    arguments here are ignored): finished cells are kept, unfinished ones continue from their
    checkpoints, into the same parent MLflow run and the same table (resume_runs_dir: where it
    is, if not under the default runs/)."""
    import ray
    from rich.console import Console

    from pipeline.coordinator import new_run_id, run_dir_for
    from pipeline.runtime import configure_jax
    from pipeline.ray_executor import driver_cache_dir, actor_env_vars, ensure_ray
    from pipeline.tracking import make_tracker

    console = console or Console(stderr=True)
    record = load_sweep_record(task, resume, resume_runs_dir) if resume else {}
    if resume:
        methods, seeds, overrides = record["methods"], record["seeds"], record["overrides"]
    configs = cell_configs(task, methods, seeds, overrides)
    first = configs[0]
    sweep_id = resume or sweep_id or f"sweep-{new_run_id()}"
    sweep_dir = run_dir_for(first, sweep_id)
    experiment = experiment_name(first)
    parent = make_tracker(first.tracking.enabled, first.tracking.uri, experiment, sweep_id,
                          tags={"task": task, "radium.sweep_id": sweep_id,
                                "methods": ",".join(methods), "seeds": ",".join(map(str, seeds)),
                                **(tags or {})},
                          resume_run_id=record.get("mlflow_parent_run_id"))
    if not resume:
        parent.log_params({"task": task, "methods": ",".join(methods),
                           "seeds": ",".join(map(str, seeds)), "overrides": " ".join(overrides),
                           "cells": len(configs)})
    owns_ray = ensure_ray(address or first.ray.address)
    configure_jax()
    # one cache for all; a cell has one CPU, so its chains run on one thread
    env = {**actor_env_vars(), "RADIUM_JAX_CACHE_DIR": driver_cache_dir(), "RADIUM_CHAIN_THREADS": "1"}
    remote = ray.remote(num_cpus=1, max_retries=2)(_run_cell).options(runtime_env={"env_vars": env})
    start = time.perf_counter() - float(record.get("wall_time_seconds", 0.0))
    status = "FAILED"
    pending = {}
    cells: list[dict[str, Any]] = []
    about = {"sweep_id": sweep_id, "task": task, "methods": list(methods), "seeds": list(seeds),
             "overrides": list(overrides), "cells_total": len(configs),
             "mlflow_parent_run_id": parent.run_id}
    try:
        for config in configs:
            run_id = f"{sweep_id}-{config.method}-s{config.seed}"
            record_file = sweep_dir / PENDING_RECORDS / f"{run_id}.json"
            summary = (_finished_cell(config, run_id, parent.run_id, sweep_id, record_file, console)
                       if resume else None)
            if summary is not None:  # finished before the interruption: kept as it is
                cells.append(cell_row(config, run_id, summary))
                continue
            pending[remote.remote(config.to_dict(), run_id, str(record_file))] = (config, run_id,
                                                                                  record_file)
        table = write_tables(sweep_dir, cells, methods, {  # at once: a stopped sweep can resume
            **about, "wall_time_seconds": time.perf_counter() - start})
        if resume:
            console.print(f"resuming {sweep_id}: {len(cells)} of {len(configs)} cells finished, "
                          f"{len(pending)} to run", highlight=False)
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1)
            config, run_id, record_file = pending.pop(done[0])
            out = ray.get(done[0])
            summary, record = out["summary"], out["record"]
            if first.tracking.enabled:
                _log_cell(config, run_id, summary, record, parent.run_id, sweep_id, record_file)
            else:
                record_file.unlink(missing_ok=True)
            row = cell_row(config, run_id, summary)
            row["node_id"] = out["node_id"]  # where it ran (none for a cell kept on resume)
            cells.append(row)
            console.print(f"[{len(cells)}/{len(configs)}] {config.method} seed {config.seed}: test "
                          f"FR {row['test_failure_rate']:.3f}, mean {row['test_mean_cost']:.3f}, "
                          f"p99 {row['test_p99_cost']:.3f} ({row['wall_time_seconds']:.0f} s)",
                          highlight=False)
            table = write_tables(sweep_dir, cells, methods, {
                **about, "wall_time_seconds": time.perf_counter() - start})
        parent.log_metrics({f"{row['method']}/{key}": value for row in table
                            for key, value in row.items() if key not in ("method", "seeds")})
        parent.log_metrics({"sweep/wall_time_seconds": time.perf_counter() - start})
        parent.log_artifacts(sweep_dir)
        status = "FINISHED"
        print_table(console, task, table)
        return SweepResult(sweep_id, sweep_dir, cells, table, parent.run_id)
    except KeyboardInterrupt:
        status = "KILLED"
        for ref in pending:
            ray.cancel(ref, force=True)
        if cells:
            console.print(f"sweep interrupted after {len(cells)} of {len(configs)} cells; their "
                          f"table is in {sweep_dir}/results.csv (sweep.json: complete false)",
                          highlight=False)
        console.print(f"continue it with `make sweep TASK={task} RESUME={sweep_id}`", highlight=False)
        raise
    finally:
        parent.end(status)
        if owns_ray:
            ray.shutdown()


def write_tables(sweep_dir: Path, cells: list[dict[str, Any]], methods: Sequence[str],
                 about: dict[str, Any]) -> list[dict[str, Any]]:
    """cells.csv, results.csv and sweep.json of the cells done so far, each written atomically.

    Why: the driver rewrites them after every finished cell, so a sweep stopped after hours
    (Ctrl-C, SIGTERM, a lost driver) keeps the table of what it finished; sweep.json says
    whether the grid is complete (`cells_done` of `cells_total`)."""
    import pandas as pd

    from hardware_export.atomic import atomic_path, write_json

    cells.sort(key=lambda r: (list(methods).index(r["method"]), r["seed"]))
    table = results_table(cells, methods)
    sweep_dir.mkdir(parents=True, exist_ok=True)
    with atomic_path(sweep_dir / "cells.csv") as tmp:
        pd.DataFrame(cells).to_csv(tmp, index=False)
    with atomic_path(sweep_dir / "results.csv") as tmp:
        pd.DataFrame(table).to_csv(tmp, index=False)
    write_json(sweep_dir / "sweep.json", {
        **about, "cells_done": len(cells),
        "complete": len(cells) == about.get("cells_total", len(cells)), "results": table})
    return table


def results_table(cells: list[dict[str, Any]], methods: Sequence[str]) -> list[dict[str, Any]]:
    """Per method with at least one cell: mean and (sample, ddof=1) std over its seeds of the
    test metrics."""
    table = []
    for method in methods:
        rows = [c for c in cells if c["method"] == method]
        if not rows:
            continue
        out: dict[str, Any] = {"method": method, "seeds": len(rows)}
        for key in [f"test_{k}" for k in TABLE_METRICS] + ["predicted_failures",
                                                           "failure_mean_pairwise_distance"]:
            values = np.array([r[key] for r in rows], float)
            out[f"{key}_mean"] = float(values.mean())
            # one seed has no spread: NaN (an empty cell in results.csv, "n/a" on screen), not 0
            out[f"{key}_std"] = float(values.std(ddof=1)) if len(values) > 1 else float("nan")
        table.append(out)
    return table


def mean_pm_std(row: dict[str, Any], key: str, digits: int = 3) -> str:
    """'mean ± std' of `key` in a table row; 'mean ± n/a' where one seed gives no spread."""
    std = row[f"{key}_std"]
    return f"{row[f'{key}_mean']:.{digits}f} ± " + ("n/a" if np.isnan(std) else f"{std:.{digits}f}")


def print_table(console, task: str, table: list[dict[str, Any]]) -> None:
    from rich.table import Table

    view = Table(title=f"{task}: test metrics, mean ± std over seeds")
    for column in ("method", "seeds", "failure rate", "mean cost", "p99 cost"):
        view.add_column(column, justify="right")
    for row in table:
        view.add_row(row["method"], str(row["seeds"]),
                     *(mean_pm_std(row, f"test_{k}") for k in ("failure_rate", "mean_cost", "p99_cost")))
    console.print(view)
