"""make sweep: the table of a grid, and its arguments validated.

The sweep end to end (cells as concurrent Ray tasks, one parent MLflow run with nested runs, the
table, a cell equal to the same run made directly) runs in tests/test_study.py, whose smoke
study is exactly one such sweep: one grid run for both instead of two."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.config import ConfigError
from pipeline.sweep import parse_list, results_table


def test_results_table_groups_by_method():
    def cell(method, seed, value):
        return {"method": method, "seed": seed, "predicted_failures": 1,
                "failure_mean_pairwise_distance": 1.0,
                **{f"test_{k}": value for k in ("failure_rate", "mean_cost", "p99_cost", "max_cost")}}

    cells = [cell("r1", 0, 1.0), cell("gd_a", 0, 10.0), cell("r1", 1, 3.0), cell("gd_a", 1, 30.0)]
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
