"""make sweep: cells as concurrent Ray tasks, one parent MLflow run with nested runs, the table."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from pipeline.config import ConfigError, load_config
from pipeline.coordinator import run_experiment

ray = pytest.importorskip("ray")

from pipeline.sweep import parse_list, results_table, run_sweep  # noqa: E402

# test_experiment's shapes (chains, steps, test set): the direct run below reuses its kernels
SMALL = ["rounds=3", "steps_per_round=3", "quench_rounds=1", "chains=4",
         "evaluation.test_set_size=64"]


def test_sweep_grid_table_and_nested_runs(ray_cluster, isolated_project):
    from mlflow.tracking import MlflowClient

    # one method, two seeds: both cells compile the same kernels at once, one per core (the
    # per-method grouping of the table is tested on its own below)
    result = run_sweep("power14", ["r1"], [0, 1], SMALL)
    assert len(result.cells) == 2
    table = pd.read_csv(result.sweep_dir / "results.csv")
    assert list(table["method"]) == ["r1"]
    for method in ("r1",):
        summaries = [json.loads((isolated_project / "runs" / "power14" /
                                 f"{result.sweep_id}-{method}-s{seed}" / "summary.json").read_text())
                     for seed in (0, 1)]
        values = np.array([s["repaired"]["mean_cost"] for s in summaries])
        row = table[table["method"] == method].iloc[0]
        np.testing.assert_allclose(row["test_mean_cost_mean"], values.mean(), rtol=1e-6)
        np.testing.assert_allclose(row["test_mean_cost_std"], values.std(ddof=1), rtol=1e-6)
        assert all(s["mlflow"]["parent_run_id"] == result.parent_run_id for s in summaries)

    client = MlflowClient(tracking_uri=f"sqlite:///{isolated_project / 'mlflow.db'}")
    parent = client.get_run(result.parent_run_id)
    assert parent.info.status == "FINISHED"
    assert parent.data.metrics["r1/test_failure_rate_mean"] == pytest.approx(
        table.loc[0, "test_failure_rate_mean"])
    children = client.search_runs([parent.info.experiment_id],
                                  filter_string=f"tags.mlflow.parentRunId = '{parent.info.run_id}'")
    assert sorted(c.data.tags["radium.run_id"] for c in children) == sorted(
        c["run_id"] for c in result.cells)
    child = children[0]
    assert child.info.status == "FINISHED"
    assert [m.step for m in client.get_metric_history(child.info.run_id, "tau")] == [1, 2, 3]
    artifacts = {a.path for a in client.list_artifacts(parent.info.run_id)}
    assert {"results.csv", "cells.csv", "sweep.json"} <= artifacts

    # a cell is an ordinary run: the same numbers as running it directly
    direct = run_experiment(load_config("power14", SMALL + ["method=r1", "seed=1", "executor=local",
                                                            "tracking.enabled=false",
                                                            "output.progress=false"]))
    cell = next(c for c in result.cells if c["method"] == "r1" and c["seed"] == 1)
    np.testing.assert_allclose(cell["test_mean_cost"], direct.summary["repaired"]["mean_cost"], rtol=1e-6)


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
