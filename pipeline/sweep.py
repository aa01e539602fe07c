"""`make sweep`: a method x seed grid run as concurrent Ray tasks, tracked as one parent MLflow run.

Each cell is one ordinary experiment (executor=local inside one Ray worker process, XLA on one
thread), so a 2-core laptop runs two cells at a time and a cluster as many as
it has CPUs. A cell records what it would log (tracking.RecordingTracker) and returns it with its
summary and the Ray node it ran on (cells.csv's node_id); the driver alone writes MLflow: one
parent run for the sweep and a nested run per cell, and a table of the test metrics (mean and std
over seeds, per method) to the parent run and to runs/<task>/sweep-<id>/results.csv (rewritten
after every finished cell, so a stopped sweep keeps the table of its finished cells). A cell
whose worker dies is retried by Ray and resumes from its own checkpoint. `--resume <sweep_id>`
continues a stopped sweep (pipeline.resume: its parts are its cells): the cells sweep.json lists
as done are kept (a finished cell the driver had not logged yet left its record in
<sweep dir>/unlogged/; one stopped before it could, finishes again from its final checkpoint),
the others continue from their checkpoints or start, into the same parent run and table.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from pipeline.config import METHOD_NAMES, ConfigError, ExperimentConfig, load_config
from pipeline.resume import (RECORD_FILES, RecordHeader, find_record, parts_to_run,
                             read_json_record, resume_command, runs_root_of, with_overrides,
                             write_json_record)
from pipeline.tracking import experiment_name

TABLE_METRICS = ("failure_rate", "mean_cost", "p99_cost", "max_cost")
SWEEP_FILE = RECORD_FILES["sweep"]  # <sweep dir>/sweep.json: its record (pipeline.resume)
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


def cell_name(method: str, seed: int) -> str:
    """A cell's part name in its sweep's record ("r1-s0"); its run id is "<sweep id>-<name>"."""
    return f"{method}-s{seed}"


def sweep_header(sweep_id: str, task: str, methods: Sequence[str], seeds: Sequence[int],
                 overrides: Sequence[str]) -> RecordHeader:
    """The resume header of a new sweep: its grid, no cell done."""
    return RecordHeader(kind="sweep", id=sweep_id, task=task,
                        plan={"methods": list(methods), "seeds": list(seeds),
                              "overrides": list(overrides)},
                        parts_total=len(methods) * len(seeds))


def _older_sweep_header(body: dict[str, Any]) -> RecordHeader:
    """The header of a sweep.json written before headers existed: its grid, and no cell listed as
    done (each is found done by its summary.json, as that version did)."""
    return sweep_header(body["sweep_id"], body["task"], body["methods"], body["seeds"],
                        body["overrides"])


@dataclass
class SweepRecord:
    """A sweep as resuming sees it (a pipeline.resume.ResumableJob): sweep.json's header (its
    grid, its finished cells) and the rest of that file (parent MLflow run, wall time, table)."""

    folder: Path
    header: RecordHeader
    body: dict[str, Any]

    @classmethod
    def load(cls, task: str, sweep_id: str, runs_dir: str | None = None) -> SweepRecord:
        """Sweep `sweep_id` of `task` under <runs_dir, default runs>/ (what `--resume` continues)."""
        where = [f"output.runs_dir={runs_dir}"] if runs_dir else []
        return cls.read(find_record("sweep", sweep_id, runs_root_of(where), task))

    @classmethod
    def read(cls, folder: Path) -> SweepRecord:
        header, body = read_json_record(Path(folder) / SWEEP_FILE, _older_sweep_header)
        return cls(Path(folder), header, body)

    def part_names(self) -> tuple[str, ...]:
        return tuple(cell_name(m, s) for m in self.header.plan["methods"]
                     for s in self.header.plan["seeds"])

    def grid(self, given: Mapping[str, Any] | None = None) -> tuple[list, list, list]:
        """Its methods, seeds and overrides; `given` ones must be the same (ResumeError)."""
        plan = with_overrides("sweep", self.header.plan, given or {}, ())
        return plan["methods"], plan["seeds"], plan["overrides"]

    @property
    def wall_time_seconds(self) -> float:
        """The sweep's wall time over its sessions so far (0 for a new sweep)."""
        return float(self.body.get("wall_time_seconds", 0.0))

    @property
    def mlflow_parent_run_id(self) -> str | None:
        return self.body.get("mlflow_parent_run_id")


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
    from pipeline.ray_executor import ensure_ray

    console = console or Console(stderr=True)
    record = SweepRecord.load(task, resume, resume_runs_dir) if resume else None
    if record is not None:
        methods, seeds, overrides = record.grid()
    configs = cell_configs(task, methods, seeds, overrides)
    sweep_id = resume or sweep_id or f"sweep-{new_run_id()}"
    if record is None:
        record = SweepRecord(run_dir_for(configs[0], sweep_id),
                             sweep_header(sweep_id, task, methods, seeds, overrides), {})
    parent = _parent_run(record, configs[0], tags, resumed=resume is not None)
    owns_ray = ensure_ray(address or configs[0].ray.address)
    configure_jax()
    start = time.perf_counter() - record.wall_time_seconds
    status, pending = "FAILED", {}
    try:
        cells, to_run = _kept_cells(record, configs, parent.run_id, console, resume is not None)
        record.header = record.header.with_started(
            {cell_name(c.method, c.seed): run_id for c, run_id, _ in to_run})
        _write_progress(record, cells, parent.run_id, start)  # at once: a stopped sweep resumes
        if resume:
            console.print(f"resuming {sweep_id}: {len(cells)} of {len(configs)} cells finished, "
                          f"{len(to_run)} to run", highlight=False)
        pending = _submit_cells(to_run)
        table = _collect_cells(record, pending, cells, parent.run_id, start, console)
        parent.log_metrics({f"{row['method']}/{key}": value for row in table
                            for key, value in row.items() if key not in ("method", "seeds")})
        parent.log_metrics({"sweep/wall_time_seconds": time.perf_counter() - start})
        parent.log_artifacts(record.folder)
        status = "FINISHED"
        print_table(console, task, table)
        return SweepResult(sweep_id, record.folder, cells, table, parent.run_id)
    except KeyboardInterrupt:
        status = "KILLED"
        for ref in pending:
            ray.cancel(ref, force=True)
        if record.header.parts_done:
            console.print(f"sweep interrupted after {len(record.header.parts_done)} of "
                          f"{len(configs)} cells; their table is in {record.folder}/results.csv "
                          f"(sweep.json: complete false)", highlight=False)
        console.print(f"continue it with `{resume_command('sweep', sweep_id, task)}`",
                      highlight=False)
        raise
    finally:
        parent.end(status)
        if owns_ray:
            ray.shutdown()


def _parent_run(record: SweepRecord, first: ExperimentConfig, tags: dict[str, str] | None,
                resumed: bool):
    """The sweep's parent MLflow run: new, with the grid as params, or the resumed sweep's own."""
    from pipeline.tracking import make_tracker

    header = record.header
    methods, seeds = ",".join(header.plan["methods"]), ",".join(map(str, header.plan["seeds"]))
    parent = make_tracker(first.tracking.enabled, first.tracking.uri, experiment_name(first),
                          header.id, tags={"task": header.task, "radium.sweep_id": header.id,
                                           "methods": methods, "seeds": seeds, **(tags or {})},
                          resume_run_id=record.mlflow_parent_run_id)
    if not resumed:
        parent.log_params({"task": header.task, "methods": methods, "seeds": seeds,
                           "overrides": " ".join(header.plan["overrides"]),
                           "cells": header.parts_total})
    return parent


def _kept_cells(record: SweepRecord, configs: list[ExperimentConfig], parent_run_id: str | None,
                console, resumed: bool) -> tuple[list[dict[str, Any]], list[tuple]]:
    """The table rows of the cells already finished (those the header lists as done, and, on
    resume, any that finished unlogged) and (config, run id, record file) of those to run."""
    from pipeline.coordinator import run_dir_for

    done = parts_to_run(record).done
    cells, to_run = [], []
    for config in configs:
        name = cell_name(config.method, config.seed)
        run_id = f"{record.header.id}-{name}"
        record_file = record.folder / PENDING_RECORDS / f"{run_id}.json"
        summary_file = run_dir_for(config, run_id) / "summary.json"
        summary = (json.loads(summary_file.read_text())
                   if name in done and summary_file.exists() else None)
        if summary is None and resumed:
            summary = _finished_cell(config, run_id, parent_run_id, record.header.id,
                                     record_file, console)
        if summary is not None:  # finished before the interruption: kept as it is
            cells.append(cell_row(config, run_id, summary))
        else:
            to_run.append((config, run_id, record_file))
    return cells, to_run


def _submit_cells(to_run: list[tuple]) -> dict:
    """Each cell as a Ray task: {its object ref: (config, run id, record file)}."""
    import ray

    from pipeline.ray_executor import actor_env_vars, driver_cache_dir

    # one cache for all; a cell has one CPU, so its chains run on one thread
    env = {**actor_env_vars(), "RADIUM_JAX_CACHE_DIR": driver_cache_dir(), "RADIUM_CHAIN_THREADS": "1"}
    remote = ray.remote(num_cpus=1, max_retries=2)(_run_cell).options(runtime_env={"env_vars": env})
    return {remote.remote(config.to_dict(), run_id, str(record_file)): (config, run_id, record_file)
            for config, run_id, record_file in to_run}


def _collect_cells(record: SweepRecord, pending: dict, cells: list[dict[str, Any]],
                   parent_run_id: str | None, start: float, console) -> list[dict[str, Any]]:
    """Wait for each cell, log it to MLflow and add it to the table and record; the table."""
    import ray

    total = record.header.parts_total
    table = results_table(cells, record.header.plan["methods"])
    while pending:
        done, _ = ray.wait(list(pending), num_returns=1)
        config, run_id, record_file = pending.pop(done[0])
        out = ray.get(done[0])
        summary, recorder = out["summary"], out["record"]
        if config.tracking.enabled:
            _log_cell(config, run_id, summary, recorder, parent_run_id, record.header.id,
                      record_file)
        else:
            record_file.unlink(missing_ok=True)
        row = cell_row(config, run_id, summary)
        row["node_id"] = out["node_id"]  # where it ran (none for a cell kept on resume)
        cells.append(row)
        console.print(f"[{len(cells)}/{total}] {config.method} seed {config.seed}: test "
                      f"FR {row['test_failure_rate']:.3f}, mean {row['test_mean_cost']:.3f}, "
                      f"p99 {row['test_p99_cost']:.3f} ({row['wall_time_seconds']:.0f} s)",
                      highlight=False)
        table = _write_progress(record, cells, parent_run_id, start)
    return table


def _write_progress(record: SweepRecord, cells: list[dict[str, Any]], parent_run_id: str | None,
                    start: float) -> list[dict[str, Any]]:
    """The tables and sweep.json of the cells done so far (write_tables); the record's header
    now lists them as done."""
    record.header = record.header.with_done(*(cell_name(r["method"], r["seed"]) for r in cells))
    return write_tables(record.folder, cells, record.header, {
        "mlflow_parent_run_id": parent_run_id, "wall_time_seconds": time.perf_counter() - start})


def write_tables(sweep_dir: Path, cells: list[dict[str, Any]], header: RecordHeader,
                 about: dict[str, Any]) -> list[dict[str, Any]]:
    """cells.csv, results.csv and sweep.json of the cells done so far, each written atomically.

    Why: the driver rewrites them after every finished cell, so a sweep stopped after hours
    (Ctrl-C, SIGTERM, a lost driver) keeps the table of what it finished; sweep.json's header
    lists the finished cells (`parts_done`), what resuming skips."""
    import pandas as pd

    from hardware_export.atomic import atomic_path

    methods = list(header.plan["methods"])
    cells.sort(key=lambda r: (methods.index(r["method"]), r["seed"]))
    table = results_table(cells, methods)
    header = header.with_done(*(cell_name(r["method"], r["seed"]) for r in cells))
    sweep_dir.mkdir(parents=True, exist_ok=True)
    with atomic_path(sweep_dir / "cells.csv") as tmp:
        pd.DataFrame(cells).to_csv(tmp, index=False)
    with atomic_path(sweep_dir / "results.csv") as tmp:
        pd.DataFrame(table).to_csv(tmp, index=False)
    write_json_record(sweep_dir / SWEEP_FILE, header, {  # the grid again, for people and tools
        "sweep_id": header.id, "task": header.task, **header.plan, **about,
        "cells_total": header.parts_total, "cells_done": len(cells),
        "complete": header.status == "finished", "results": table})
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
