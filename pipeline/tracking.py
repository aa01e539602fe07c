"""MLflow tracking from the coordinator only: params once, metrics per round in batches, artifacts.

Defaults to a SQLite store in the project folder (MLflow 3.18 refuses the ./mlruns file store)
with file artifacts under <project dir>/mlartifacts; nothing needs to be started by hand.
Experiments are tagged as classic model development, and `make mlflow-ui` prints each one's
runs-table address (a browser that has not chosen "Model training" opens MLflow 3.18 on its GenAI
overview whatever the tag); runs are named after what they ran (`<task>-<method>-s<seed>-
<executor>`), so the table tells them apart.
"""

from __future__ import annotations

import contextlib
import fcntl
import functools
import math
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any, Callable, Iterator, Mapping, Protocol

from pipeline.runtime import project_dir


def default_tracking_uri() -> str:
    return f"sqlite:///{project_dir() / 'mlflow.db'}"


# The experiment tag that marks an experiment as classic model development (MLflow's enum
# ExperimentKind); the UI's first screen follows the address's workflowType, then the browser's
# last choice, so print_runs_table_links gives the address that opens the runs table.
EXPERIMENT_KIND_TAG = "mlflow.experimentKind"
EXPERIMENT_KIND = "custom_model_development"


def run_display_name(run_name: str, tags: Mapping[str, str]) -> str:
    """The name the MLflow runs table shows: `<task>-<method>-s<seed>-<executor>` when the tags
    say what ran (an experiment or a sweep cell), else `run_name` (a sweep, a study, a pretrain);
    the run's folder id stays in its tag radium.run_id."""
    if not all(tags.get(key) for key in ("task", "method", "seed")):
        return run_name
    parts = [tags["task"], tags["method"], f"s{tags['seed']}"]
    if tags.get("executor"):
        parts.append(str(tags["executor"]))
    return "-".join(str(part) for part in parts)


def ensure_experiment(client, name: str, artifact_location: str | None) -> str:
    """The id of experiment `name`, created if missing, tagged EXPERIMENT_KIND (an existing
    experiment without a kind gets it; one whose kind was chosen in the UI keeps that choice)."""
    import mlflow

    exp = client.get_experiment_by_name(name)
    if exp is None:
        try:
            return client.create_experiment(name, artifact_location=artifact_location,
                                            tags={EXPERIMENT_KIND_TAG: EXPERIMENT_KIND})
        except mlflow.exceptions.MlflowException:  # created concurrently by another run
            exp = client.get_experiment_by_name(name)
            if exp is None:
                raise
    if EXPERIMENT_KIND_TAG not in exp.tags:
        client.set_experiment_tag(exp.experiment_id, EXPERIMENT_KIND_TAG, EXPERIMENT_KIND)
    return exp.experiment_id


def open_client(uri: str):
    """MlflowClient for `uri`; an SQLite store is opened under an exclusive lock on <db>.lock.

    Why: opening an SQLite store creates and migrates its tables, and two processes doing that at
    once (two `make experiment` on a fresh checkout) leave the database half-migrated for good:
    every later open fails (test_first_opens_of_a_fresh_sqlite_store_at_once_leave_it_usable)."""
    from mlflow.tracking import MlflowClient

    prefix = "sqlite:///"
    if not uri.startswith(prefix):
        return MlflowClient(tracking_uri=uri)
    db = Path(uri[len(prefix):])
    db.parent.mkdir(parents=True, exist_ok=True)
    with open(db.with_name(db.name + ".lock"), "a") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # released when the file closes
        return MlflowClient(tracking_uri=uri)


@contextlib.contextmanager
def sigint_deferred() -> Iterator[None]:
    """Hold a Ctrl-C until the block is done, then deliver it to the handler that was in place.

    A KeyboardInterrupt inside an SQLite write can leave its connection holding the database lock
    (MLflow rolls back on Exception, not on BaseException), and the run's final `set_terminated`
    then fails with "database is locked" instead of marking the run KILLED. No-op off the main thread."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    held: list[tuple[int, Any]] = []
    previous = signal.signal(signal.SIGINT, lambda signum, frame: held.append((signum, frame)))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
        if held and callable(previous):
            previous(*held[0])
        elif held and previous == signal.SIG_DFL:
            signal.raise_signal(signal.SIGINT)


def _uninterrupted(method: Callable) -> Callable:
    @functools.wraps(method)
    def wrapper(*args, **kwargs):
        with sigint_deferred():
            return method(*args, **kwargs)
    return wrapper


class Tracker(Protocol):
    """What the coordinator logs through: one run's params, metrics per step, tags and artifacts."""

    uri: str | None  # the tracking store (None: nothing is stored)
    experiment_id: str | None
    run_id: str | None
    # True when a resumed run's tracker holds nothing of its earlier sessions (it logs them again)
    starts_empty: bool

    def log_params(self, params: Mapping[str, Any]) -> None: ...
    def log_metrics(self, metrics: Mapping[str, float], step: int | None = None) -> None: ...
    def set_tags(self, tags: Mapping[str, str]) -> None: ...
    def log_artifacts(self, folder: Path) -> None: ...
    def end(self, status: str = "FINISHED") -> None: ...
    def last_step(self, key: str) -> int: ...


def experiment_name(config) -> str:
    """The MLflow experiment of a run of `config` (tracking.experiment, default radium-<task>)."""
    return config.tracking.experiment or f"radium-{config.task}"


class NullTracker:
    """Tracking switched off (tracking.enabled=false): every call is a no-op."""

    uri: str | None = None
    run_id: str | None = None
    experiment_id: str | None = None
    starts_empty = False  # nothing to log again: nothing is kept

    def log_params(self, params: Mapping[str, Any]) -> None: ...
    def log_metrics(self, metrics: Mapping[str, float], step: int | None = None) -> None: ...
    def set_tags(self, tags: Mapping[str, str]) -> None: ...
    def log_artifacts(self, folder: Path) -> None: ...
    def end(self, status: str = "FINISHED") -> None: ...
    def last_step(self, key: str) -> int: return -1


def _loggable(metrics: Mapping[str, float], step: int | None) -> Iterator[tuple[str, float]]:
    """The finite (key, value) pairs, which MLflow can store. NaN means "not measured" here (a
    round without a test evaluation, one seed's spread) and is left out quietly; an infinite
    value is a result MLflow cannot hold, so it is left out with a warning (rounds.csv keeps it)."""
    for key, value in metrics.items():
        if value is None:
            continue
        value = float(value)
        if math.isfinite(value):
            yield key, value
        elif not math.isnan(value):
            print(f"warning: MLflow cannot store {key} = {value} (step {step}); it is in the run "
                  f"folder's rounds.csv / summary.json only", file=sys.stderr)


class MlflowTracker:
    """One MLflow run, written through MlflowClient (no global fluent state).

    `run_name` is the run's id; the name MLflow shows is run_display_name(run_name, tags)."""

    starts_empty = False  # a resumed run continues its MLflow run, which keeps what it logged

    @_uninterrupted
    def __init__(self, uri: str | None, experiment: str, run_name: str, tags: Mapping[str, str],
                 resume_run_id: str | None = None, parent_run_id: str | None = None):
        import mlflow

        self.uri = uri or default_tracking_uri()
        self._client = open_client(self.uri)
        if resume_run_id is not None:  # continue an interrupted run: same run, status RUNNING again
            try:
                run = self._client.get_run(resume_run_id)
            except mlflow.exceptions.MlflowException as err:
                from pipeline.config import ConfigError

                raise ConfigError(f"resume: MLflow run {resume_run_id} not found in {self.uri} "
                                  f"({err}); pass tracking.enabled=false to resume without it, or "
                                  f"tracking.uri=<the store it was logged to>") from None
            self.experiment_id, self.run_id = run.info.experiment_id, resume_run_id
            previous = run.info.status
            if previous == "RUNNING":  # its driver was killed before it could end the run
                self._client.set_terminated(resume_run_id, status="KILLED")
                previous = "KILLED"
            self._client.set_tag(resume_run_id, "radium.previous_session", previous)
            self._client.update_run(resume_run_id, status="RUNNING")
            return
        artifacts = (project_dir() / "mlartifacts").as_uri() if self.uri.startswith("sqlite") else None
        self.experiment_id = ensure_experiment(self._client, experiment, artifacts)
        tags = dict(tags)
        if parent_run_id is not None:
            tags["mlflow.parentRunId"] = parent_run_id
        run = self._client.create_run(self.experiment_id, run_name=run_display_name(run_name, tags),
                                      tags=tags)
        self.run_id = run.info.run_id

    @_uninterrupted
    def log_params(self, params: Mapping[str, Any]) -> None:
        from mlflow.entities import Param

        items = [Param(k, _param_text(v)) for k, v in sorted(params.items())]
        for i in range(0, len(items), 100):  # MLflow caps a batch at 100 params
            self._client.log_batch(self.run_id, params=items[i:i + 100])

    @_uninterrupted
    def log_metrics(self, metrics: Mapping[str, float], step: int | None = None) -> None:
        from mlflow.entities import Metric

        now = int(time.time() * 1000)
        items = [Metric(k, v, now, step or 0) for k, v in _loggable(metrics, step)]
        for i in range(0, len(items), 1000):
            self._client.log_batch(self.run_id, metrics=items[i:i + 1000])

    @_uninterrupted
    def set_tags(self, tags: Mapping[str, str]) -> None:
        from mlflow.entities import RunTag

        self._client.log_batch(self.run_id, tags=[RunTag(k, str(v)) for k, v in tags.items()])

    @_uninterrupted
    def log_artifacts(self, folder: Path) -> None:
        self._client.log_artifacts(self.run_id, str(folder))

    @_uninterrupted
    def end(self, status: str = "FINISHED") -> None:
        self._client.set_terminated(self.run_id, status=status)

    @_uninterrupted
    def log_metric_rows(self, rows: list[tuple[Mapping[str, float], int]]) -> None:
        """Many steps' metrics in as few batches as MLflow allows (1000 values each)."""
        from mlflow.entities import Metric

        now = int(time.time() * 1000)
        items = [Metric(k, v, now, step) for metrics, step in rows for k, v in _loggable(metrics, step)]
        for i in range(0, len(items), 1000):
            self._client.log_batch(self.run_id, metrics=items[i:i + 1000])

    @_uninterrupted
    def last_step(self, key: str) -> int:
        """The highest step logged for metric `key` (-1 if none): a resumed run skips those."""
        history = self._client.get_metric_history(self.run_id, key)
        return max((m.step for m in history), default=-1)


class RecordingTracker:
    """Records what a run would log, as plain data, for another process to replay into MLflow
    (a sweep cell runs in a Ray worker; only the sweep's driver writes to the tracking store)."""

    uri: str | None = None
    experiment_id: str | None = None
    run_id: str | None = None
    starts_empty = True  # a resumed run logs its params and earlier rounds into it again

    def __init__(self):
        self.params: dict[str, Any] = {}
        self.metric_rows: list[tuple[dict[str, float], int]] = []
        self.tags: dict[str, str] = {}
        self.artifact_dirs: list[str] = []
        self.status: str | None = None

    def log_params(self, params: Mapping[str, Any]) -> None:
        self.params.update({k: _param_text(v) for k, v in params.items()})

    def log_metrics(self, metrics: Mapping[str, float], step: int | None = None) -> None:
        self.metric_rows.append(({k: float(v) for k, v in metrics.items() if v is not None}, step or 0))

    def set_tags(self, tags: Mapping[str, str]) -> None:
        self.tags.update({k: str(v) for k, v in tags.items()})

    def log_artifacts(self, folder: Path) -> None:
        self.artifact_dirs.append(str(folder))

    def end(self, status: str = "FINISHED") -> None:
        self.status = status

    def last_step(self, key: str) -> int:
        return -1

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON data (a finished sweep cell leaves it in <sweep dir>/unlogged/, see pipeline.sweep)."""
        return {"params": self.params, "metric_rows": [[m, step] for m, step in self.metric_rows],
                "tags": self.tags, "artifact_dirs": self.artifact_dirs, "status": self.status}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "RecordingTracker":
        out = cls()
        out.params, out.tags = dict(data["params"]), dict(data["tags"])
        out.metric_rows = [(dict(m), int(step)) for m, step in data["metric_rows"]]
        out.artifact_dirs, out.status = list(data["artifact_dirs"]), data["status"]
        return out

    def replay(self, into: "MlflowTracker") -> None:
        into.log_params(self.params)
        if self.tags:
            into.set_tags(self.tags)
        into.log_metric_rows(self.metric_rows)
        for folder in self.artifact_dirs:
            into.log_artifacts(Path(folder))
        into.end(self.status or "FAILED")


def _param_text(value: Any) -> str:
    text = "null" if value is None else str(value)
    return text if len(text) <= 6000 else text[:5997] + "..."


def make_tracker(enabled: bool, uri: str | None, experiment: str, run_name: str,
                 tags: Mapping[str, str], resume_run_id: str | None = None,
                 parent_run_id: str | None = None) -> Tracker:
    if not enabled:
        return NullTracker()
    return MlflowTracker(uri, experiment, run_name, tags, resume_run_id=resume_run_id,
                         parent_run_id=parent_run_id)


def print_runs_table_links(uri: str, base_url: str) -> None:
    """Print each experiment's address that opens on its runs table: MLflow 3.18 opens an
    experiment on its GenAI overview in a browser that has not chosen "Model training" yet."""
    client = open_client(uri)
    for experiment in client.search_experiments():
        if experiment.name == "Default":
            continue
        print(f"{experiment.name}: {base_url}/#/experiments/{experiment.experiment_id}"
              "?workflowType=machine_learning")
