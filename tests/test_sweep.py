"""make sweep: the table of a grid, and its arguments validated.

The sweep end to end (cells as concurrent Ray tasks, one parent MLflow run with nested runs, the
table, a cell equal to the same run made directly) runs in tests/test_study.py, whose smoke
study is exactly one such sweep: one grid run for both instead of two."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.config import ConfigError
from pipeline.sweep import parse_list, results_table, sweep_header, write_tables


def _cell(method, seed, value):
    return {"method": method, "seed": seed, "predicted_failures": 1,
            "failure_mean_pairwise_distance": 1.0,
            **{f"test_{k}": value for k in ("failure_rate", "mean_cost", "p99_cost", "max_cost")}}


def test_results_table_groups_by_method():
    cells = [_cell("r1", 0, 1.0), _cell("gd_a", 0, 10.0), _cell("r1", 1, 3.0), _cell("gd_a", 1, 30.0)]
    table = results_table(cells, ["r1", "gd_a"])
    assert [row["method"] for row in table] == ["r1", "gd_a"]
    assert table[0]["test_mean_cost_mean"] == 2.0 and table[1]["test_mean_cost_mean"] == 20.0
    assert table[1]["test_p99_cost_std"] == pytest.approx(np.std([10.0, 30.0], ddof=1))


def test_results_table_single_seed_has_no_std():
    """One seed has no spread: NaN (an empty results.csv cell, "n/a" on screen), not a 0 that
    reads as four identical seeds."""
    from pipeline.sweep import mean_pm_std

    cells = [{"method": "r1", "seed": 0, "predicted_failures": 2,
              "failure_mean_pairwise_distance": 1.0,
              **{f"test_{k}": 1.0 for k in ("failure_rate", "mean_cost", "p99_cost", "max_cost")}}]
    (row,) = results_table(cells, ["r1"])
    assert row["seeds"] == 1 and np.isnan(row["test_mean_cost_std"])
    assert mean_pm_std(row, "test_mean_cost") == "1.000 ± n/a"


def test_tables_after_each_cell_survive_an_interrupted_sweep(tmp_path):
    """The driver rewrites the tables after every finished cell: a grid stopped after 3 of 4
    cells leaves the 3 rows, a table of the methods that ran, and sweep.json saying incomplete."""
    import json

    import pandas as pd

    header = sweep_header("sweep-x", "power14", ["r1", "gd_a"], [0, 1], ["rounds=3"])
    about = {"wall_time_seconds": 1.0}
    cells = []
    for method, seed, value in [("gd_a", 0, 10.0), ("r1", 1, 3.0), ("r1", 0, 1.0)]:
        cells.append(_cell(method, seed, value))
        write_tables(tmp_path, cells, header, about)
    rows = pd.read_csv(tmp_path / "cells.csv")
    assert list(zip(rows["method"], rows["seed"])) == [("r1", 0), ("r1", 1), ("gd_a", 0)]
    table = pd.read_csv(tmp_path / "results.csv")
    assert list(table["method"]) == ["r1", "gd_a"] and list(table["seeds"]) == [2, 1]
    record = json.loads((tmp_path / "sweep.json").read_text())
    assert (record["cells_done"], record["complete"]) == (3, False)
    assert (record["resume"]["parts_done"], record["resume"]["status"]) == (
        ["r1-s0", "r1-s1", "gd_a-s0"], "running")  # what resuming skips
    assert record["methods"] == ["r1", "gd_a"] and record["overrides"] == ["rounds=3"]
    cells.append(_cell("gd_a", 1, 30.0))
    write_tables(tmp_path, cells, header, about)
    record = json.loads((tmp_path / "sweep.json").read_text())
    assert (record["cells_done"], record["complete"]) == (4, True)
    assert record["resume"]["status"] == "finished"
    assert not list(tmp_path.glob(".*.tmp")), "no temporary file left behind"
    wider = sweep_header("sweep-x", "power14", ["r1", "gd_a", "r0"], [0, 1], [])
    only_r1 = write_tables(tmp_path, cells[:2], wider, about)
    assert [row["method"] for row in only_r1] == ["r1"]  # methods with no finished cell: no row


@pytest.mark.parametrize("text,allowed,kind,fragment", [
    ("r1,nope", ("r1", "r0"), str, "'nope' is not one of r1, r0"),
    ("0,x", None, int, "'x' is not a int"),
    ("0,0", None, int, "lists an entry twice"),
    ("", None, int, "comma-separated list"),
])
def test_sweep_lists_are_validated(text, allowed, kind, fragment):
    with pytest.raises(ConfigError, match=fragment):
        parse_list("--seeds", text, allowed, kind)


def test_sweep_cli_rejects_bad_methods(capsys):
    from pipeline.cli import main

    assert main(["sweep", "power14", "--methods", "r1,bogus"]) == 2
    assert "--methods: 'bogus' is not one of" in capsys.readouterr().err


def test_sweep_resume_arguments_are_checked(isolated_project, capsys):
    from pipeline.cli import main

    assert main(["sweep", "power14", "--resume", "sweep-nope"]) == 2
    assert "error: resume: no sweep 'sweep-nope' of task power14" in capsys.readouterr().err
    elsewhere = isolated_project / "elsewhere"  # output.runs_dir= says where the sweep is
    assert main(["sweep", "power14", "--resume", "sweep-nope", f"output.runs_dir={elsewhere}"]) == 2
    assert f"{elsewhere}/power14/sweep-nope/sweep.json does not exist" in capsys.readouterr().err
    write_tables(isolated_project / "runs" / "power14" / "sweep-a", [],
                 sweep_header("sweep-a", "power14", ["r1"], [0, 1], ["rounds=3"]), {})
    assert main(["sweep", "power14", "--resume", "sweep-a", "--seeds", "1", "rounds=3"]) == 2
    assert "error: resume: seeds cannot change when resuming a sweep" in capsys.readouterr().err
    assert main(["sweep", "power14", "--resume", "sweep-a", "rounds=2"]) == 2
    assert "error: resume: overrides cannot change" in capsys.readouterr().err


SMOKE = ("rounds=3", "steps_per_round=3", "quench_rounds=1", "chains=4",
         "evaluation.test_set_size=64")  # conf/study.yaml's smoke profile: kernels the suite shares


def test_an_interrupted_sweep_resumes_into_its_table_and_parent_run(ray_cluster, isolated_project,
                                                                     monkeypatch):
    """Ctrl-C right after the first finished cell (write_tables raising where the handler would
    have), then `--resume`: the finished cell is kept as it was, the other one runs (or continues
    from its checkpoint) with its result unchanged, into one table and one parent MLflow run
    (FINISHED), one nested run per cell holding its params and every round."""
    import json

    import pandas as pd
    from mlflow.tracking import MlflowClient

    import pipeline.sweep as sweep
    from pipeline.config import load_config
    from pipeline.coordinator import run_experiment

    write_tables = sweep.write_tables

    def interrupt_after_first_cell(sweep_dir, cells, *args):
        write_tables(sweep_dir, cells, *args)
        if cells:  # not the empty table written at the start
            raise KeyboardInterrupt

    monkeypatch.setattr(sweep, "write_tables", interrupt_after_first_cell)
    with pytest.raises(KeyboardInterrupt):
        sweep.run_sweep("power14", ["r1"], [0, 1], SMOKE)
    monkeypatch.setattr(sweep, "write_tables", write_tables)
    (record_file,) = (isolated_project / "runs" / "power14").glob("sweep-*/sweep.json")
    record = json.loads(record_file.read_text())
    assert (record["cells_done"], record["complete"]) == (1, False)
    cell_dir = {seed: record_file.parent.parent / f"{record['sweep_id']}-r1-s{seed}" for seed in (0, 1)}
    (logged,) = pd.read_csv(record_file.parent / "cells.csv")["seed"]  # the cell the driver took
    kept = (cell_dir[logged] / "summary.json").read_text()
    # the other cell was cut short, or had finished too (both run at once) without being logged:
    # then its MLflow data waits in unlogged/ for the resumed driver
    other = 1 - logged
    unlogged = list((record_file.parent / "unlogged").glob("*.json"))
    assert [p.stem for p in unlogged] in ([], [cell_dir[other].name])
    if unlogged:  # as if stopped between its summary and its record: it must finish again
        unlogged[0].unlink()

    result = sweep.run_sweep("power14", ["gd_a"], [7], (), resume=record["sweep_id"])  # its own grid
    assert [(c["method"], c["seed"]) for c in result.cells] == [("r1", 0), ("r1", 1)]
    assert (cell_dir[logged] / "summary.json").read_text() == kept  # not run again
    assert json.loads(record_file.read_text())["complete"] is True
    assert not list((record_file.parent / "unlogged").glob("*.json"))
    assert result.parent_run_id == record["mlflow_parent_run_id"]

    client = MlflowClient(tracking_uri=f"sqlite:///{isolated_project / 'mlflow.db'}")
    parent = client.get_run(result.parent_run_id)
    assert parent.info.status == "FINISHED" and "r1/test_failure_rate_mean" in parent.data.metrics
    children = client.search_runs([parent.info.experiment_id],
                                  filter_string=f"tags.mlflow.parentRunId = '{parent.info.run_id}'")
    assert sorted(c.data.tags["radium.run_id"] for c in children) == [
        f"{record['sweep_id']}-r1-s{seed}" for seed in (0, 1)]
    for child in children:
        assert child.data.params["method"] == "r1" and "test/failure_rate" in child.data.metrics
        assert [m.step for m in client.get_metric_history(child.info.run_id, "tau")] == [1, 2, 3]
        assert [m.step for m in client.get_metric_history(child.info.run_id, "test/failure_rate")][0] == 0

    direct = run_experiment(load_config("power14", [*SMOKE, "method=r1", f"seed={other}",
                                                    "executor=local", "tracking.enabled=false",
                                                    "output.progress=false"]))
    row = next(c for c in result.cells if c["seed"] == other)
    np.testing.assert_allclose(row["test_mean_cost"], direct.summary["repaired"]["mean_cost"], rtol=1e-6)
