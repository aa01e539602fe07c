"""`make study`: the paper's comparison study, one sweep (method x seed grid) per task, then its report.

The study's plan lives in conf/study.yaml (tasks, methods, seeds and per-task override profiles,
validated at load). Each task runs as an ordinary `pipeline.sweep` (cells as Ray tasks, nested
MLflow runs); the study adds one MLflow run in experiment "radium-study" that names its sweeps,
and `pipeline.study_report` turns the sweeps' MLflow runs into figures and tables. A stopped
study resumes through pipeline.resume: its parts are its tasks' sweeps, the one it was in resumed.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import yaml

from pipeline.config import CONF_DIR, METHOD_NAMES, ConfigError
from pipeline.resume import (RECORD_FILES, RecordHeader, find_record, parts_to_run,
                             read_json_record, resume_command, runs_root_of, study_root,
                             with_overrides, write_json_record)

STUDY_FILE = CONF_DIR / "study.yaml"
STUDY_EXPERIMENT = "radium-study"
STUDY_KEYS = ("tasks", "methods", "seeds", "profiles")
STUDY_FILE_NAME = RECORD_FILES["study"]  # runs/study/<id>/study.json: its record (pipeline.resume)
# what a continued study may change in its plan: more tasks (its methods, seeds, profile are its own)
STUDY_OVERRIDABLE = ("tasks",)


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

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> StudyPlan:
        return cls(data["profile"], tuple(data["tasks"]), tuple(data["methods"]),
                   tuple(int(s) for s in data["seeds"]),
                   {t: tuple(o) for t, o in data["overrides"].items()})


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
    return study_root() / study_id


def _older_study_header(body: dict[str, Any]) -> RecordHeader:
    """The header of a study.json written before headers existed: its plan, the tasks in its
    `sweeps` done, the sweeps in its `running` begun."""
    tasks = body["plan"]["tasks"]
    return RecordHeader(kind="study", id=body["study_id"], task=None, plan=body["plan"],
                        parts_total=len(tasks), parts_started=dict(body.get("running") or {})
                        ).with_done(*(t for t in tasks if t in body["sweeps"]))


@dataclass
class StudyRecord:
    """A study as resuming sees it (a pipeline.resume.ResumableJob): study.json's header (its
    plan, finished task sweeps, the one it was in) and the rest (its sweeps, MLflow run, machine)."""

    folder: Path
    header: RecordHeader
    body: dict[str, Any]

    @classmethod
    def load(cls, study_id: str) -> StudyRecord:
        folder = find_record("study", study_id, runs_root_of(()))
        header, body = read_json_record(folder / STUDY_FILE_NAME, _older_study_header)
        body.pop("running", None)  # an older record's: its header holds it now
        return cls(folder, header, body)

    @classmethod
    def new(cls, study_id: str, plan: StudyPlan, mlflow_run_id: str | None,
            tracking_uri: str) -> StudyRecord:
        header = RecordHeader(kind="study", id=study_id, task=None, plan=plan.to_dict(),
                              parts_total=len(plan.tasks))
        return cls(study_dir(study_id), header, {"study_id": study_id, "sweeps": {},
                                                 "mlflow_run_id": mlflow_run_id,
                                                 "tracking_uri": tracking_uri})

    def part_names(self) -> tuple[str, ...]:
        return tuple(self.header.plan["tasks"])

    @property
    def mlflow_run_id(self) -> str | None:
        return self.body.get("mlflow_run_id")

    def plan(self) -> StudyPlan:
        return StudyPlan.from_dict(self.header.plan)

    def continued(self, plan: StudyPlan) -> StudyRecord:
        """This study going on with `plan`: its tasks are added after the study's own (with
        plan's overrides); its profile, methods and seeds must be the study's (ResumeError)."""
        own = self.header.plan
        given = {"profile": plan.profile, "methods": list(plan.methods),
                 "seeds": list(plan.seeds), "tasks": list(plan.tasks)}
        merged = with_overrides("study", own, given, STUDY_OVERRIDABLE)
        merged["tasks"] = list(dict.fromkeys([*own["tasks"], *plan.tasks]))
        merged["overrides"] = {t: own["overrides"].get(t, list(plan.overrides.get(t, ())))
                               for t in merged["tasks"]}
        return StudyRecord(self.folder, self.header.with_plan(merged, len(merged["tasks"])),
                           self.body)

    def save(self) -> None:
        """study.json, atomically: what a continued study goes on from."""
        write_json_record(self.folder / STUDY_FILE_NAME, self.header,
                          {**self.body, "plan": self.header.plan})  # the plan, for the report

    def start_sweep(self, task: str, sweep_id: str) -> None:
        """Name `task`'s sweep before it starts, so that a continued study resumes that sweep."""
        self.header = self.header.with_started({task: sweep_id})
        self.save()

    def finish_sweep(self, task: str, sweep: dict[str, Any]) -> None:
        """Record `task`'s finished sweep (its id, folder, parent MLflow run, wall time)."""
        self.body["sweeps"][task] = sweep
        self.body["wall_time_seconds"] = sum(s["wall_time_seconds"]
                                             for s in self.body["sweeps"].values())
        self.body["machine"] = machine_description()
        self.header = self.header.with_done(task)
        self.save()  # progress survives an interruption


def run_study(plan: StudyPlan, address: str | None = None, report: bool = True,
              out_dir: Path | None = None, console=None, study_id: str | None = None) -> Path:
    """Run every task's sweep of `plan` (one after the other, each across all CPUs), record the
    study in runs/study/<id>/study.json and MLflow, then write the report. Returns the study dir.

    With `study_id` of an earlier study, only its missing tasks run (an interrupted study goes
    on, its interrupted sweep resumed, or tasks are added), into the same record and MLflow run."""
    from rich.console import Console

    from pipeline.config import load_config

    console = console or Console(stderr=True)
    record, parent = _open_study(plan, load_config(plan.tasks[0]).tracking, study_id)
    status = "FAILED"
    try:
        parts = parts_to_run(record)
        for task in parts.to_run:
            _run_task_sweep(record, task, parts.continued.get(task), parent, address, console)
        if report:
            from pipeline.study_report import write_report

            write_report(record.folder, out_dir=out_dir, tracker=parent, console=console)
        parent.log_artifacts(record.folder)
        status = "FINISHED"
        return record.folder
    except KeyboardInterrupt:
        status = "KILLED"
        console.print(f"study {record.header.id} interrupted; continue it with "
                      f"`{resume_command('study', record.header.id)}`", highlight=False)
        raise
    finally:
        parent.end(status)


def _open_study(plan: StudyPlan, tracking, study_id: str | None):
    """The study's record and its MLflow run: the continued study's own, or new ones."""
    from pipeline.coordinator import new_run_id
    from pipeline.tracking import default_tracking_uri, make_tracker

    if study_id is not None:
        record = StudyRecord.load(study_id).continued(plan)
        return record, make_tracker(tracking.enabled, tracking.uri, STUDY_EXPERIMENT, study_id,
                                    tags={}, resume_run_id=record.mlflow_run_id)
    study_id = f"study-{new_run_id()}"
    parent = make_tracker(tracking.enabled, tracking.uri, STUDY_EXPERIMENT, study_id,
                          tags={"radium.study_id": study_id, "profile": plan.profile})
    parent.log_params({"profile": plan.profile, "methods": ",".join(plan.methods),
                       "seeds": ",".join(map(str, plan.seeds))})
    return StudyRecord.new(study_id, plan, parent.run_id,
                           tracking.uri or default_tracking_uri()), parent


def _run_task_sweep(record: StudyRecord, task: str, interrupted: str | None, parent, address,
                    console) -> None:
    """`task`'s sweep: the interrupted one resumed, else a new one, named in the record first."""
    from pipeline.config import load_config
    from pipeline.coordinator import new_run_id
    from pipeline.sweep import SweepRecord, run_sweep

    plan = record.plan()
    overrides = plan.overrides.get(task, ())
    console.print(f"[bold]study {record.header.id}: {task}[/bold] "
                  f"({' '.join(overrides) or 'conf as is'})")
    # where the task's sweep keeps its folder (a task's overrides may move it)
    runs_dir = load_config(task, overrides).output.runs_dir
    if interrupted:
        try:
            SweepRecord.load(task, interrupted, runs_dir)
        except ConfigError:  # stopped before it wrote its record: start it again
            interrupted = None
    if not interrupted:
        parent.log_params({f"overrides.{task}": " ".join(overrides)})
        record.start_sweep(task, f"sweep-{new_run_id()}")
    result = run_sweep(task, plan.methods, plan.seeds, overrides, address=address,
                       console=console, tags={"radium.study_id": record.header.id},
                       resume=interrupted, sweep_id=record.header.parts_started[task],
                       resume_runs_dir=runs_dir)
    sweep = {"sweep_id": result.sweep_id, "sweep_dir": str(result.sweep_dir),
             "mlflow_parent_run_id": result.parent_run_id,
             "wall_time_seconds": SweepRecord.read(result.sweep_dir).wall_time_seconds}
    record.finish_sweep(task, sweep)
    parent.log_metrics({f"wall_time_seconds/{task}": sweep["wall_time_seconds"],
                        "study/wall_time_seconds": record.body["wall_time_seconds"]})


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
