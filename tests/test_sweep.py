"""make sweep: the table of a grid, and its arguments validated.

The sweep end to end (cells as concurrent Ray tasks, one parent MLflow run with nested runs, the
table, a cell equal to the same run made directly) runs in tests/test_study.py, whose smoke
study is exactly one such sweep: one grid run for both instead of two."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.config import ConfigError
from pipeline.sweep import parse_list, results_table, write_tables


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


def test_results_table_single_seed_has_zero_std():
    cells = [{"method": "r1", "seed": 0, "predicted_failures": 2,
              "failure_mean_pairwise_distance": 1.0,
              **{f"test_{k}": 1.0 for k in ("failure_rate", "mean_cost", "p99_cost", "max_cost")}}]
    (row,) = results_table(cells, ["r1"])
    assert row["seeds"] == 1 and row["test_mean_cost_std"] == 0.0


def test_tables_after_each_cell_survive_an_interrupted_sweep(tmp_path):
    """The driver rewrites the tables after every finished cell: a grid stopped after 3 of 4
    cells leaves the 3 rows, a table of the methods that ran, and sweep.json saying incomplete."""
    import json

    import pandas as pd

    about = {"sweep_id": "sweep-x", "cells_total": 4}
    cells = []
    for method, seed, value in [("gd_a", 0, 10.0), ("r1", 1, 3.0), ("r1", 0, 1.0)]:
        cells.append(_cell(method, seed, value))
        write_tables(tmp_path, cells, ["r1", "gd_a"], about)
    rows = pd.read_csv(tmp_path / "cells.csv")
    assert list(zip(rows["method"], rows["seed"])) == [("r1", 0), ("r1", 1), ("gd_a", 0)]
    table = pd.read_csv(tmp_path / "results.csv")
    assert list(table["method"]) == ["r1", "gd_a"] and list(table["seeds"]) == [2, 1]
    record = json.loads((tmp_path / "sweep.json").read_text())
    assert (record["cells_done"], record["complete"]) == (3, False)
    cells.append(_cell("gd_a", 1, 30.0))
    write_tables(tmp_path, cells, ["r1", "gd_a"], about)
    record = json.loads((tmp_path / "sweep.json").read_text())
    assert (record["cells_done"], record["complete"]) == (4, True)
    assert not list(tmp_path.glob(".*.tmp")), "no temporary file left behind"
    only_r1 = write_tables(tmp_path, cells[:2], ["r1", "gd_a", "r0"], about)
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
