"""`make study`: the paper's comparison study, one sweep (method x seed grid) per task, then its report.

The study's plan lives in conf/study.yaml (tasks, methods, seeds and per-task override profiles,
validated at load). Each task runs as an ordinary `pipeline.sweep` (cells as Ray tasks, nested
MLflow runs); the study adds one MLflow run in experiment "radium-study" that names its sweeps,
and `pipeline.study_report` turns the sweeps' MLflow runs into figures and tables.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import yaml

from pipeline.config import CONF_DIR, METHOD_NAMES, ConfigError
from pipeline.resume import read_record, require_unchanged

STUDY_FILE = CONF_DIR / "study.yaml"
STUDY_EXPERIMENT = "radium-study"
STUDY_KEYS = ("tasks", "methods", "seeds", "profiles")


@dataclass(frozen=True)
class StudyPlan:
    """What a study runs: tasks x methods x seeds, with `overrides[task]` from one profile."""

    profile: str
    tasks: tuple[str, ...]
    methods: tuple[str, ...]
    seeds: tuple[int, ...]
    overrides: dict[str, tuple[str, ...]]

    def to_dict(self) -> dict[str, Any]:
        return {"profile": self.profile, "tasks": list(self.tasks), "methods": list(self.methods),
                "seeds": list(self.seeds),
                "overrides": {t: list(self.overrides.get(t, ())) for t in self.tasks}}


def _string_list(name: str, value: Any) -> list[str]:
    if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
        raise ConfigError(f"{name} must be a list of strings, got {value!r}")
    return value


def profile_overrides(profile: str, path: Path = STUDY_FILE) -> dict[str, tuple[str, ...]]:
    """Per-task overrides of `profile`: one name in conf/study.yaml, or several joined by commas
    ("paper,laptop": the research settings at the laptop budget), applied left to right."""
    from envs import task_names

    data = yaml.safe_load(Path(path).read_text()) or {}
    profiles = data.get("profiles") or {}
    names = [name.strip() for name in str(profile).split(",")]
    known = task_names()
    overrides: dict[str, tuple[str, ...]] = {}
    for name in names:
        if name not in profiles:
            raise ConfigError(f"profile {name!r} is not in {Path(path).name}; "
                              f"allowed: {', '.join(profiles)} (or several joined by commas)")
        table = profiles[name] or {}
        if not isinstance(table, dict):
            raise ConfigError(f"profiles.{name} must map task names to override lists")
        for t, items in table.items():
            if t not in known:
                raise ConfigError(f"profiles.{name}: {t!r} is not a task; known: {', '.join(known)}")
            overrides[t] = overrides.get(t, ()) + tuple(_string_list(f"profiles.{name}.{t}", items))
    return overrides


def load_study_plan(profile: str = "default", tasks: Sequence[str] | None = None,
                    methods: Sequence[str] | None = None, seeds: Sequence[int] | None = None,
                    path: Path = STUDY_FILE) -> StudyPlan:
    """The plan of `profile` in conf/study.yaml; tasks/methods/seeds given here replace the file's.

    Every task's overrides are checked by loading its config, so a typo fails before any run."""
    from envs import task_names
    from pipeline.sweep import cell_configs

    data = yaml.safe_load(Path(path).read_text()) or {}
    unknown = sorted(set(data) - set(STUDY_KEYS))
    if unknown:
        raise ConfigError(f"{path.name}: unknown key(s) {', '.join(unknown)}; allowed: "
                          f"{', '.join(STUDY_KEYS)}")
    overrides = profile_overrides(profile, path)
    tasks = list(tasks) if tasks else _string_list("tasks", data.get("tasks"))
    methods = list(methods) if methods else _string_list("methods", data.get("methods"))
    seeds = list(seeds) if seeds is not None else data.get("seeds")
    if not isinstance(seeds, list) or not seeds or not all(isinstance(s, int) for s in seeds):
        raise ConfigError(f"seeds must be a non-empty list of integers, got {seeds!r}")
    for m in methods:
        if m not in METHOD_NAMES:
            raise ConfigError(f"methods: {m!r} is not one of {', '.join(METHOD_NAMES)}")
    known = task_names()
    for t in tasks:
        if t not in known:
            raise ConfigError(f"tasks: {t!r} is not a task; known tasks: {', '.join(known)}")
    for t in tasks:  # every cell's config (a method may reject a task's overrides: quench_rounds)
        cell_configs(t, methods, seeds, overrides.get(t, ()))
    return StudyPlan(profile, tuple(tasks), tuple(methods), tuple(int(s) for s in seeds), overrides)


def study_dir(study_id: str) -> Path:
    from pipeline.runtime import project_dir

    return project_dir() / "runs" / "study" / study_id


def run_study(plan: StudyPlan, address: str | None = None, report: bool = True,
              out_dir: Path | None = None, console=None, study_id: str | None = None) -> Path:
    """Run every task's sweep of `plan` (one after the other, each across all CPUs), record the
    study in runs/study/<id>/study.json and MLflow, then write the report. Returns the study dir.

    With `study_id` of an earlier study, only its missing tasks run (an interrupted study goes
    on, or tasks are added), into the same study record and MLflow run."""
    import json

    from rich.console import Console

    from hardware_export.atomic import write_json
    from pipeline.config import load_config
    from pipeline.coordinator import new_run_id
    from pipeline.sweep import load_sweep_record, run_sweep
    from pipeline.tracking import default_tracking_uri, make_tracker

    console = console or Console(stderr=True)
    tracking = load_config(plan.tasks[0]).tracking
    if study_id is not None:
        folder = study_dir(study_id)
        record = read_record(folder / "study.json",
                             f"no study {study_id!r}: {folder / 'study.json'} does not exist")
        old = record["plan"]
        require_unchanged(f"study {study_id}", old, {"profile": plan.profile,
                                                     "methods": list(plan.methods),
                                                     "seeds": list(plan.seeds)})
        plan = StudyPlan(plan.profile, tuple(dict.fromkeys([*old["tasks"], *plan.tasks])),
                         plan.methods, plan.seeds, plan.overrides)
        record["plan"] = plan.to_dict()
        parent = make_tracker(tracking.enabled, tracking.uri, STUDY_EXPERIMENT, study_id, tags={},
                              resume_run_id=record.get("mlflow_run_id"))
    else:
        study_id = f"study-{new_run_id()}"
        folder = study_dir(study_id)
        parent = make_tracker(tracking.enabled, tracking.uri, STUDY_EXPERIMENT, study_id,
                              tags={"radium.study_id": study_id, "profile": plan.profile})
        parent.log_params({"profile": plan.profile, "methods": ",".join(plan.methods),
                           "seeds": ",".join(map(str, plan.seeds))})
        record = {"study_id": study_id, "plan": plan.to_dict(), "sweeps": {},
                  "mlflow_run_id": parent.run_id,
                  "tracking_uri": tracking.uri or default_tracking_uri()}
    status = "FAILED"
    try:
        for task in plan.tasks:
            if task in record["sweeps"]:
                continue
            console.print(f"[bold]study {study_id}: {task}[/bold] "
                          f"({' '.join(plan.overrides.get(task, ())) or 'conf as is'})")
            running = record.setdefault("running", {})
            interrupted = running.get(task)  # a sweep this study started and did not finish
            # where the task's sweep keeps its folder (a task's overrides may move it)
            runs_dir = load_config(task, plan.overrides.get(task, ())).output.runs_dir
            if interrupted:
                try:
                    load_sweep_record(task, interrupted, runs_dir)
                except ConfigError:  # stopped before it wrote its record: start it again
                    interrupted = None
            if not interrupted:
                parent.log_params({f"overrides.{task}": " ".join(plan.overrides.get(task, ()))})
                running[task] = f"sweep-{new_run_id()}"
                write_json(folder / "study.json", record)  # a continued study resumes this sweep
            result = run_sweep(task, plan.methods, plan.seeds, plan.overrides.get(task, ()),
                               address=address, console=console,
                               tags={"radium.study_id": study_id}, resume=interrupted,
                               sweep_id=running[task], resume_runs_dir=runs_dir)
            sweep_record = json.loads((result.sweep_dir / "sweep.json").read_text())
            record["sweeps"][task] = {"sweep_id": result.sweep_id,
                                      "sweep_dir": str(result.sweep_dir),
                                      "mlflow_parent_run_id": result.parent_run_id,
                                      "wall_time_seconds": sweep_record["wall_time_seconds"]}
            running.pop(task)
            record["wall_time_seconds"] = sum(s["wall_time_seconds"]
                                              for s in record["sweeps"].values())
            record["machine"] = machine_description()
            write_json(folder / "study.json", record)  # progress survives an interruption
            parent.log_metrics({f"wall_time_seconds/{task}":
                                record["sweeps"][task]["wall_time_seconds"],
                                "study/wall_time_seconds": record["wall_time_seconds"]})
        if report:
            from pipeline.study_report import write_report

            write_report(folder, out_dir=out_dir, tracker=parent, console=console)
        parent.log_artifacts(folder)
        status = "FINISHED"
        return folder
    except KeyboardInterrupt:
        status = "KILLED"
        raise
    finally:
        parent.end(status)


def machine_description() -> dict[str, Any]:
    """CPU model, core count and memory of this machine (for the report's 'measured on')."""
    import os
    import platform

    import psutil

    model = platform.processor() or "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {"cpu": model, "cores": os.cpu_count(),
            "memory_gib": round(psutil.virtual_memory().total / 2 ** 30, 1),
            "python": platform.python_version(), "platform": platform.platform()}
