"""The resume mechanism run, sweep and study share (pipeline.resume): finding a record by id, the
header's bookkeeping of finished parts, the override checks, records cut off mid-part, and
records written before headers existed. Files only: no run, no Ray (those are in
test_experiment, test_faults, test_sweep and test_study)."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from pipeline.checkpoint import (BEFORE_ROUND_0, Checkpoint, CheckpointError, RunRecord,
                                 load_checkpoint, save_checkpoint)
from pipeline.cli import main
from pipeline.coordinator import RESUME_OVERRIDABLE
from pipeline.resume import (RecordHeader, ResumeError, find_record, parts_to_run,
                             read_json_record, with_overrides, write_json_record)
from pipeline.study import StudyRecord
from pipeline.sweep import SweepRecord, sweep_header, write_tables

ROOT = Path(__file__).resolve().parent.parent


def _checkpoint(run_id="run-a", round_index=2, rounds=4, task="power14") -> Checkpoint:
    return Checkpoint(round_index=round_index, thetas=np.zeros((3, 4)), phis=np.ones((3, 2)),
                      theta_logdensity=np.zeros(3), phi_logdensity=np.zeros(3), best_chain=1,
                      initial={}, repaired={}, history=[], run_id=run_id,
                      config={"task": task, "chains": 3, "rounds": rounds, "seed": 0,
                              "executor": "local", "ray": {"address": None}})


def _sweep(project: Path, sweep_id="sweep-a", task="power14") -> Path:
    folder = project / "runs" / task / sweep_id
    write_tables(folder, [], sweep_header(sweep_id, task, ["r1"], [0, 1], ["rounds=3"]), {})
    return folder


def _study(project: Path, study_id="study-a") -> Path:
    folder = project / "runs" / "study" / study_id
    header = RecordHeader("study", study_id, None, {"profile": "smoke", "tasks": ["power14"],
                                                    "methods": ["r1"], "seeds": [0],
                                                    "overrides": {"power14": []}}, 1)
    write_json_record(folder / "study.json", header, {"study_id": study_id, "sweeps": {}})
    return folder


def test_an_id_of_another_kind_names_the_command_that_resumes_it(isolated_project, capsys):
    _sweep(isolated_project)
    _study(isolated_project)
    save_checkpoint(isolated_project / "runs" / "power57" / "run-a", _checkpoint(task="power57"))
    cases = [(["experiment", "power14", "--resume", "sweep-a"],
              "sweep-a is a sweep of task power14, not a run: use `make sweep TASK=power14 "
              "RESUME=sweep-a`"),
             (["sweep", "power14", "--resume", "study-a"],
              "study-a is a study, not a sweep: use `make study RESUME=study-a`"),
             (["study", "--resume", "sweep-a"], "sweep-a is a sweep of task power14, not a study"),
             (["experiment", "power14", "--resume", "run-a"],  # another task's run
              "run-a is a run of task power57, not power14: use `make experiment TASK=power57 "
              "RESUME=run-a`")]
    for argv, message in cases:
        assert main(argv) == 2, argv
        err = capsys.readouterr().err
        assert err.count("error: ") == 1 and f"error: resume: {message}" in err, err


def test_a_missing_id_is_one_error_line_naming_where_it_was_looked_for(isolated_project, capsys):
    runs = isolated_project / "runs"
    for argv, message in [
            (["experiment", "power14", "--resume", "nope"],
             f"no run 'nope' of task power14: {runs}/power14/nope/checkpoint.npz does not exist"),
            (["sweep", "power14", "--resume", "nope"],
             f"no sweep 'nope' of task power14: {runs}/power14/nope/sweep.json does not exist"),
            (["study", "--resume", "nope"],
             f"no study 'nope': {runs}/study/nope/study.json does not exist"),
            (["study", "--resume", "../x"], "'../x' is not a study id (the name of its folder)")]:
        assert main(argv) == 2, argv
        assert f"error: resume: {message}\n" in capsys.readouterr().err
    with pytest.raises(ResumeError, match="no run 'nope' under"):  # no task: every task folder
        find_record("run", "nope", runs)


def test_the_header_keeps_the_parts_done_begun_and_the_status():
    header = RecordHeader("study", "s", None, {"tasks": ["a", "b", "c"]}, 3)
    header = header.with_started({"a": "sweep-1"}).with_done("b")
    assert (header.parts_done, header.parts_started, header.status) == (("b",), {"a": "sweep-1"},
                                                                          "running")
    header = header.with_done("a", "b")  # done twice: listed once; no longer begun
    assert (header.parts_done, header.parts_started) == (("b", "a"), {})
    assert header.with_done("c").status == "finished"
    assert header.with_done("c").with_plan({"tasks": ["a", "b", "c", "d"]}, 4).status == "running"
    assert RecordHeader.from_json(json.loads(json.dumps(header.to_json())), Path("x")) == header


@dataclass
class _Job:
    """The smallest ResumableJob: a header and its part names."""

    header: RecordHeader
    names: tuple[str, ...]

    def part_names(self) -> tuple[str, ...]:
        return self.names


def test_parts_to_run_keeps_the_done_and_continues_the_begun():
    header = RecordHeader("sweep", "w", "t", {}, 4).with_done("r1-s1").with_started(
        {"r1-s0": "w-r1-s0"})
    plan = parts_to_run(_Job(header, ("r1-s0", "r1-s1", "r0-s0", "r0-s1")))
    assert plan.done == ("r1-s1",) and plan.to_run == ("r1-s0", "r0-s0", "r0-s1")
    assert plan.continued == {"r1-s0": "w-r1-s0"}
    with pytest.raises(ResumeError, match="counts 4 parts, its plan has 3: the record was edited"):
        parts_to_run(_Job(header, ("r1-s0", "r1-s1", "r0-s0")))
    with pytest.raises(ResumeError, match="lists r1-s1"):
        parts_to_run(_Job(header, ("a", "b", "c", "d")))


def test_overrides_only_where_allowed_or_unchanged():
    config = {"seed": 0, "executor": "local", "ray": {"address": None}, "rounds": 4}
    out = with_overrides("run", config, {"executor": "ray", "ray.address": "auto", "seed": 0},
                         RESUME_OVERRIDABLE)
    assert out == {**config, "executor": "ray", "ray": {"address": "auto"}}
    assert config["executor"] == "local"  # the record's own is left alone
    with pytest.raises(ResumeError, match="seed cannot change when resuming a run .*allowed: "
                                          "executor, ray., output.progress"):
        with_overrides("run", config, {"seed": 3}, RESUME_OVERRIDABLE)
    with pytest.raises(ResumeError, match="rounds2 cannot change"):  # not a field: not unchanged
        with_overrides("run", config, {"rounds2": 4}, RESUME_OVERRIDABLE)
    record = SweepRecord(Path("w"), sweep_header("w", "t", ["r1"], [0, 1], ["rounds=3"]), {})
    assert record.grid({"seeds": [0, 1]}) == (["r1"], [0, 1], ["rounds=3"])
    with pytest.raises(ResumeError, match="methods cannot change when resuming a sweep"):
        record.grid({"methods": ["r0"]})


def test_a_run_record_says_which_rounds_are_left(tmp_path):
    """Before its initial evaluation nothing is done (it starts over from round 0); after round
    2 of 4, rounds 3 and 4 remain; once summary.json exists the run is finished."""
    started = _checkpoint(round_index=0)
    started.extra[BEFORE_ROUND_0] = True
    save_checkpoint(tmp_path, started)
    assert parts_to_run(RunRecord.load(tmp_path)).to_run == ("0", "1", "2", "3", "4")
    save_checkpoint(tmp_path, _checkpoint(round_index=2))
    record = RunRecord.load(tmp_path)
    assert parts_to_run(record).to_run == ("3", "4") and record.header.status == "running"
    stored = json.loads(str(np.load(tmp_path / "checkpoint.npz")["header"]))["resume"]
    assert (stored["kind"], stored["id"], stored["parts_done"]) == ("run", "run-a", ["0", "1", "2"])
    (tmp_path / "summary.json").write_text("{}")
    assert RunRecord.load(tmp_path).header.status == "finished"


def _rewrite_checkpoint_header(path: Path, edit) -> None:
    with np.load(path) as data:
        arrays = {name: data[name] for name in data.files}
    header = json.loads(str(arrays.pop("header")))
    edit(header)
    with open(path, "wb") as f:
        np.savez(f, header=np.array(json.dumps(header)), **arrays)


def test_a_checkpoint_without_a_header_resumes_and_an_edited_one_is_refused(tmp_path):
    path = save_checkpoint(tmp_path, _checkpoint(round_index=2))
    _rewrite_checkpoint_header(path, lambda h: h.pop("resume"))  # as written before headers
    assert parts_to_run(RunRecord.load(tmp_path)).to_run == ("3", "4")
    _rewrite_checkpoint_header(path, lambda h: h.update(resume={
        **_checkpoint(round_index=3).header()["resume"]}))
    with pytest.raises(CheckpointError, match=r"its resume header \(4 parts done\) disagrees with "
                                              r"its round 2"):
        load_checkpoint(tmp_path)
    _rewrite_checkpoint_header(path, lambda h: h.update(resume={"version": 9}))
    with pytest.raises(CheckpointError, match="written by a newer version .*header version 9"):
        load_checkpoint(tmp_path)


def test_a_record_cut_off_while_a_part_finishes_is_the_one_before(tmp_path, monkeypatch):
    """A kill in the middle of writing the record leaves the previous one whole: the part that
    was finishing is not listed as done, so it runs again (from its own checkpoint)."""
    import envs.atomic

    header = RecordHeader("study", "s", None, {"tasks": ["a", "b"]}, 2).with_started({"a": "w"})
    write_json_record(tmp_path / "study.json", header, {"sweeps": {}})
    real_replace = envs.atomic.os.replace

    def killed_before_the_rename(*args):
        raise KeyboardInterrupt

    monkeypatch.setattr(envs.atomic.os, "replace", killed_before_the_rename)
    with pytest.raises(KeyboardInterrupt):
        write_json_record(tmp_path / "study.json", header.with_done("a"), {"sweeps": {"a": {}}})
    monkeypatch.setattr(envs.atomic.os, "replace", real_replace)
    again, body = read_json_record(tmp_path / "study.json", lambda body: None)
    assert again == header and body == {"sweeps": {}}
    assert parts_to_run(_Job(again, ("a", "b"))).continued == {"a": "w"}


def test_records_written_before_headers_existed_resume(isolated_project):
    """An older study.json (the committed study's) and sweep.json have no header: theirs comes
    from their own fields (a study's finished sweeps; a sweep's grid, its cells found done by
    their summaries)."""
    folder = isolated_project / "runs" / "study" / "study-old"
    folder.mkdir(parents=True)
    older = json.loads((ROOT / "docs" / "results" / "study.json").read_text())
    older["running"] = {"formation10": "sweep-x"}
    del older["sweeps"]["formation10"]
    (folder / "study.json").write_text(json.dumps(older))
    record = StudyRecord.load("study-old")
    assert record.header.id == older["study_id"] and record.plan().profile == "laptop"
    assert parts_to_run(record).to_run == ("formation10",)
    assert parts_to_run(record).continued == {"formation10": "sweep-x"}
    sweep = isolated_project / "runs" / "power14" / "sweep-old"
    sweep.mkdir(parents=True)
    (sweep / "sweep.json").write_text(json.dumps({
        "sweep_id": "sweep-old", "task": "power14", "methods": ["r1"], "seeds": [0, 1],
        "overrides": [], "cells_total": 2, "mlflow_parent_run_id": None, "cells_done": 1,
        "complete": False, "results": [], "wall_time_seconds": 3.0}))
    old = SweepRecord.load("power14", "sweep-old")
    assert old.grid() == (["r1"], [0, 1], []) and old.wall_time_seconds == 3.0
    assert parts_to_run(old).to_run == ("r1-s0", "r1-s1")


def test_a_continued_study_may_add_tasks_and_nothing_else(isolated_project):
    from pipeline.study import StudyPlan

    _study(isolated_project)
    record = StudyRecord.load("study-a")
    more = StudyPlan("smoke", ("power57",), ("r1",), (0,), {"power57": ("rounds=2",)})
    continued = record.continued(more)
    assert continued.part_names() == ("power14", "power57")
    assert continued.header.plan["overrides"] == {"power14": [], "power57": ["rounds=2"]}
    assert continued.header.parts_total == 2
    with pytest.raises(ResumeError, match="seeds cannot change when resuming a study"):
        record.continued(StudyPlan("smoke", ("power14",), ("r1",), (0, 1), {}))


def test_make_study_resume_goes_on_with_the_study_s_own_plan(isolated_project, monkeypatch, capsys):
    """`study --resume <id>` needs no profile or tasks: the study's record has them (the sweep is
    a stand-in here); a different method is refused before anything runs."""
    import pipeline.sweep as sweep

    _study(isolated_project)
    calls = []

    def fake_sweep(task, methods, seeds, overrides, **kwargs):
        calls.append((task, list(methods), list(seeds), list(overrides), kwargs["resume"]))
        folder = isolated_project / "runs" / task / kwargs["sweep_id"]
        write_tables(folder, [], sweep_header(kwargs["sweep_id"], task, methods, seeds, overrides),
                     {"wall_time_seconds": 1.0})
        return sweep.SweepResult(kwargs["sweep_id"], folder, [], [], None)

    monkeypatch.setattr(sweep, "run_sweep", fake_sweep)
    assert main(["study", "--resume", "study-a", "--methods", "r0"]) == 2
    assert "error: resume: methods cannot change when resuming a study" in capsys.readouterr().err
    assert main(["study", "--resume", "study-a", "--no-report"]) == 0
    assert calls == [("power14", ["r1"], [0], [], None)]
    header = StudyRecord.load("study-a").header
    assert (header.parts_done, header.status) == (("power14",), "finished")
