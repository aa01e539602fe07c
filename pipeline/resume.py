"""One resume mechanism for a run, a sweep and a study: the header their records share, finding
a record by id, the overrides a resumed job may take, and which of its parts must still run.

A job is a list of named parts (a run: its rounds, "0" being the initial evaluation; a sweep: its
cells, "r1-s0"; a study: its tasks' sweeps). Its record (a run's checkpoint.npz, a sweep's
sweep.json, a study's study.json) holds the same header, rewritten atomically as each part
finishes, so a job stopped at any point goes on with the parts its header does not list as done.
"""

from __future__ import annotations

import copy
import json
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable, Iterable, Literal, Mapping, Protocol, Sequence, get_args

from pipeline.config import ConfigError, OutputConfig, parse_override, set_dotted
from pipeline.runtime import project_dir

Kind = Literal["run", "sweep", "study"]
Status = Literal["running", "finished"]
RECORD_VERSION = 1  # of the header; a record without one was written before headers existed
HEADER_KEY = "resume"  # the header's key in a record's JSON (for a run: its checkpoint's header)
RECORD_FILES: dict[str, str] = {"run": "checkpoint.npz", "sweep": "sweep.json", "study": "study.json"}
_COMMANDS = {"run": "experiment", "sweep": "sweep", "study": "study"}


class ResumeError(ConfigError):
    """No record of that id, one of another kind or task, a damaged header, or a change that
    resuming cannot make: bad input, one `error: resume: ...` line and exit status 2."""


@dataclass(frozen=True)
class RecordHeader:
    """Which job a record is, what it runs and which of its parts are done.

    Why: finding, checking and continuing a run, a sweep or a study reads these fields alone."""

    kind: Kind
    id: str
    task: str | None  # a run's or a sweep's task; None for a study (it spans tasks)
    plan: dict[str, Any]  # what it runs: a run's config, a sweep's grid, a study's plan
    parts_total: int
    parts_done: tuple[str, ...] = ()
    # parts begun and not done, each with the id of its own record, which continues it
    parts_started: dict[str, str] = field(default_factory=dict)
    status: Status = "running"  # "finished": every part done (a run: its summary.json written)

    def with_started(self, started: Mapping[str, str]) -> RecordHeader:
        """This header with the parts `started` (part -> the id of its own record) begun."""
        return replace(self, parts_started={**self.parts_started, **started})

    def with_done(self, *parts: str) -> RecordHeader:
        """This header with `parts` done (no longer begun); finished once every part is done."""
        done = tuple(dict.fromkeys([*self.parts_done, *parts]))
        started = {p: i for p, i in self.parts_started.items() if p not in done}
        return replace(self, parts_done=done, parts_started=started,
                       status=_status(len(done), self.parts_total))

    def with_plan(self, plan: dict[str, Any], parts_total: int) -> RecordHeader:
        """This header running `plan` of `parts_total` parts (a study given more tasks)."""
        return replace(self, plan=plan, parts_total=parts_total,
                       status=_status(len(self.parts_done), parts_total))

    def to_json(self) -> dict[str, Any]:
        return {"version": RECORD_VERSION, "kind": self.kind, "id": self.id, "task": self.task,
                "plan": self.plan, "parts_total": self.parts_total,
                "parts_done": list(self.parts_done), "parts_started": dict(self.parts_started),
                "status": self.status}

    @classmethod
    def from_json(cls, data: Any, where: Path) -> RecordHeader:
        """The header `data` read from `where`; ResumeError naming the file when it is not one
        this version reads."""
        version = data.get("version") if isinstance(data, dict) else None
        if isinstance(version, int) and version > RECORD_VERSION:
            raise ResumeError(f"resume: {where} was written by a newer version of the pipeline "
                              f"(header version {version}; this one reads {RECORD_VERSION})")
        try:
            header = cls(kind=data["kind"], id=data["id"], task=data["task"], plan=data["plan"],
                         parts_total=data["parts_total"], parts_done=tuple(data["parts_done"]),
                         parts_started=dict(data["parts_started"]), status=data["status"])
        except (KeyError, TypeError, ValueError) as err:
            raise ResumeError(f"resume: {where}: its {HEADER_KEY!r} header is damaged "
                              f"({type(err).__name__}: {err})") from None
        if (header.kind not in get_args(Kind) or header.status not in get_args(Status)
                or not isinstance(header.parts_total, int) or not isinstance(header.plan, dict)
                or not all(isinstance(p, str) for p in (*header.parts_done, *header.parts_started))):
            raise ResumeError(f"resume: {where}: its {HEADER_KEY!r} header is damaged "
                              f"(kind {header.kind!r}, status {header.status!r})")
        return header


def _status(done: int, total: int) -> Status:
    return "finished" if done == total else "running"


class ResumableJob(Protocol):
    """A run, a sweep or a study as resuming sees it: its record's header and its parts.

    Why: the coordinator, the sweep and the study ask `parts_to_run` what is left through this."""

    @property
    def header(self) -> RecordHeader: ...

    def part_names(self) -> tuple[str, ...]:
        """Every part of the job, in the order it runs them (from its plan)."""
        ...


@dataclass(frozen=True)
class ResumePlan:
    """What a resumed job keeps and what it runs: its parts split by its record's header."""

    done: tuple[str, ...]  # finished: kept as they are
    to_run: tuple[str, ...]  # the others, in order
    continued: dict[str, str]  # those of to_run begun before: part -> the record that continues it


def parts_to_run(job: ResumableJob) -> ResumePlan:
    """Which parts of `job` are finished and which must run (a run: the rounds after its
    checkpoint; a sweep: the cells not done; a study: the task sweeps not done, the
    interrupted one continued); ResumeError when the header does not fit the job's plan."""
    header, names = job.header, job.part_names()
    strays = [p for p in header.parts_done if p not in names]
    if len(names) != header.parts_total or strays:
        listed = f" and lists {', '.join(strays)}" if strays else ""
        raise ResumeError(f"resume: {header.kind} {header.id}: its record counts "
                          f"{header.parts_total} parts{listed}, its plan has {len(names)}: the "
                          f"record was edited or is damaged")
    to_run = tuple(p for p in names if p not in header.parts_done)
    return ResumePlan(done=tuple(p for p in names if p in header.parts_done), to_run=to_run,
                      continued={p: header.parts_started[p] for p in to_run
                                 if p in header.parts_started})


def write_json_record(path: Path, header: RecordHeader, body: Mapping[str, Any]) -> None:
    """`body` with `header` under "resume", written to `path` atomically (a reader sees the old
    record or this one, never half of one)."""
    from hardware_export.atomic import write_json

    write_json(path, {**body, HEADER_KEY: header.to_json()})


def read_json_record(path: Path, older: Callable[[dict[str, Any]], RecordHeader]
                     ) -> tuple[RecordHeader, dict[str, Any]]:
    """The header and the rest of the JSON record at `path`; `older` makes the header of a record
    written before headers existed, from its own fields, so that it resumes too."""
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError) as err:
        raise ResumeError(f"resume: {path} cannot be read ({type(err).__name__}: {err})") from None
    if not isinstance(data, dict):
        raise ResumeError(f"resume: {path} holds {type(data).__name__}, not a JSON object")
    body = {k: v for k, v in data.items() if k != HEADER_KEY}
    if HEADER_KEY in data:
        return RecordHeader.from_json(data[HEADER_KEY], path), body
    try:
        return older(body), body
    except (KeyError, TypeError, ValueError) as err:
        raise ResumeError(f"resume: {path} has neither a {HEADER_KEY!r} header nor the fields of "
                          f"an older record ({type(err).__name__}: {err})") from None


def resume_command(kind: str, record_id: str, task: str | None = None) -> str:
    """The command that resumes it (what an interruption prints and a wrong-kind error names)."""
    where = f" TASK={task}" if task and kind != "study" else ""
    return f"make {_COMMANDS[kind]}{where} RESUME={record_id}"


def study_root() -> Path:
    """Where studies keep their folders: runs/study/ of the project."""
    return project_dir() / "runs" / "study"


def find_record(kind: Kind, record_id: str, runs_root: Path, task: str | None = None) -> Path:
    """The folder of `kind` `record_id` (runs_root/<task>/<id>/, a study's runs/study/<id>/); with
    no task, the one task folder holding it. ResumeError saying what the id is instead when it
    is another kind's or another task's, or that there is no such id."""
    if not record_id or record_id.startswith(".") or any(c in record_id for c in "/*?["):
        raise ResumeError(f"resume: {record_id!r} is not a {kind} id (the name of its folder)")
    found = _records_named(record_id, runs_root)
    mine = [(t, p) for k, t, p in found if k == kind and (task is None or t == task)]
    if len(mine) > 1:
        raise ResumeError(f"resume: {kind} id {record_id!r} exists for several tasks: "
                          f"{', '.join(str(t) for t, _ in mine)}; name the task")
    if mine:
        return mine[0][1]
    if found:
        other, other_task, _ = found[0]
        what = f"a {other}" + (f" of task {other_task}" if other_task else "")
        instead = f"not {task}" if other == kind else f"not a {kind}"
        raise ResumeError(f"resume: {record_id} is {what}, {instead}: use "
                          f"`{resume_command(other, record_id, other_task)}`")
    expected = (study_root() / record_id if kind == "study" else
                runs_root / task / record_id if task else None)
    raise ResumeError(f"resume: no {kind} {record_id!r}" + (
        f" of task {task}" if task and kind != "study" else "") + (
        f": {expected / RECORD_FILES[kind]} does not exist" if expected else f" under {runs_root}"))


def _records_named(record_id: str, runs_root: Path) -> list[tuple[Kind, str | None, Path]]:
    """Every record folder called `record_id`: (its kind, its task, the folder)."""
    studies = study_root()
    folders = {p.resolve(): p for p in [*sorted(runs_root.glob(f"*/{record_id}")),
                                        studies / record_id] if p.is_dir()}
    found: list[tuple[Kind, str | None, Path]] = []
    for folder in folders.values():
        if folder.parent.resolve() == studies.resolve():
            found.append(("study", None, folder))  # a study's folder, before or after its record
        elif (folder / RECORD_FILES["sweep"]).is_file():
            found.append(("sweep", folder.parent.name, folder))
        else:  # a run's (its checkpoint is missing only where it never completed its set-up)
            found.append(("run", folder.parent.name, folder))
    return found


def runs_root_of(overrides: Iterable[str]) -> Path:
    """Where a resumed run's or sweep's folder is looked for: output.runs_dir=... among
    `overrides`, else the default (its own config is only known once it is found)."""
    runs_dir = Path(str(parsed_overrides(overrides).get("output.runs_dir", OutputConfig().runs_dir)))
    return runs_dir if runs_dir.is_absolute() else project_dir() / runs_dir


def parsed_overrides(overrides: Iterable[str]) -> dict[str, Any]:
    """key=value texts as {key: parsed value} (a key given twice: its last value)."""
    return dict(parse_override(text) for text in overrides)


def with_overrides(kind: Kind, recorded: Mapping[str, Any], given: Mapping[str, Any],
                   allowed: Sequence[str]) -> dict[str, Any]:
    """A copy of `recorded` (what the job runs) with `given` set, each key `allowed` (a field, or
    a section ending in '.') or left as it was: a resumed part must compute what it would have."""
    data = copy.deepcopy(dict(recorded))
    missing = object()
    for key, value in given.items():
        if not any(key == f or (f.endswith(".") and key.startswith(f)) for f in allowed):
            node: Any = data
            for part in key.split("."):
                node = node.get(part, missing) if isinstance(node, dict) else missing
            if node != value:
                raise ResumeError(
                    f"resume: {key} cannot change when resuming a {kind} (it goes on with its "
                    f"own, so that its result is the uninterrupted {kind}'s); allowed: "
                    f"{', '.join(allowed) or 'none'}")
        set_dotted(data, key, value)
    return data
