"""make study: the plan file is validated, the report's statistics are right, and a tiny study
runs end to end into figures, tables and results.md read back from MLflow."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from pipeline.config import ConfigError
from pipeline.study import load_study_plan
from pipeline.study_report import failure_diversity, normaliser, orderings


def test_study_plan_profiles_and_validation(tmp_path):
    plan = load_study_plan("laptop")
    assert plan.tasks == ("power14", "power57", "search6v10", "search12v20", "formation5",
                          "formation10")
    assert plan.methods == ("r1", "r0", "gd_a", "gd_r", "l2c") and plan.seeds == (0, 1, 2, 3)
    assert "power14" not in plan.overrides  # power runs the paper's config as is
    assert load_study_plan("paper", tasks=["power14"], seeds=[5]).seeds == (5,)
    with pytest.raises(ConfigError, match="profile .fast. is not in study.yaml; allowed: default, paper"):
        load_study_plan("fast")
    with pytest.raises(ConfigError, match="tasks: 'power99' is not a task"):
        load_study_plan("paper", tasks=["power99"])
    with pytest.raises(ConfigError, match="methods: 'sgd' is not one of"):
        load_study_plan("paper", methods=["sgd"])
    bad = tmp_path / "study.yaml"
    bad.write_text("tasks: [power14]\nmethods: [r1]\nseeds: [0]\nprofiles:\n"
                   "  p: {power14: [rounds=two]}\n")
    with pytest.raises(ConfigError, match="rounds"):
        load_study_plan("p", path=bad)
    # a later method or seed that the overrides do not suit fails at load too, not hours in
    bad.write_text("tasks: [power14]\nmethods: [gd_r, r1]\nseeds: [0]\nprofiles:\n"
                   "  p: {power14: [rounds=5]}\n")
    with pytest.raises(ConfigError, match="quench_rounds must be between 0 and rounds=5 for method r1"):
        load_study_plan("p", path=bad)
    bad.write_text("tasks: [power14]\nmethods: [r1]\nseeds: [0, -1]\nprofiles: {p: {}}\n")
    with pytest.raises(ConfigError, match="seed must be an integer in"):
        load_study_plan("p", path=bad)
    bad.write_text("tasks: [power14]\nmethods: [r1]\nseeds: [0]\nprofile: {}\nprofiles: {p: {}}\n")
    with pytest.raises(ConfigError, match="unknown key.*profile"):
        load_study_plan("p", path=bad)


def test_normaliser_matches_the_paper_rule():
    norm = normaliser(values_max=10.0, values_min=2.0)  # m = 2 - 0.2 = 1.8
    np.testing.assert_allclose(norm([1.8, 10.0, 5.9]), [0.0, 1.0, 0.5])
    norm = normaliser(values_max=1.0, values_min=-1.0)  # m = -1.1
    np.testing.assert_allclose(norm([-1.1, 1.0]), [0.0, 1.0])


class _Task:
    failure_level = 0.0


def test_failure_diversity_counts_modes_and_spread():
    reference = {"mean": np.zeros(3), "std": np.ones(3), "mean_distance": 2.0,
                 "median_distance": 2.0}
    rng = np.random.default_rng(0)
    centres = np.array([[5.0, 0, 0], [-5.0, 0, 0]])
    phis = np.concatenate([c + 0.05 * rng.normal(size=(4, 3)) for c in centres])
    costs = np.ones(8)
    out = failure_diversity(_Task(), phis, costs, reference)
    assert out["failure_modes"] == 2 and out["failing_members"] == 8
    assert out["failure_spread"] == pytest.approx(
        np.mean([np.linalg.norm(a - b) for i, a in enumerate(phis) for b in phis[i + 1:]]) / 2.0)
    costs[:4] = -1.0  # one cluster no longer fails
    assert failure_diversity(_Task(), phis, costs, reference)["failure_modes"] == 1
    assert failure_diversity(_Task(), phis, -costs * 0 - 1, reference)["failure_modes"] == 0


def test_orderings_report_which_claims_hold():
    table = [{"task": "t", "method": m, "failure_rate_mean": v}
             for m, v in (("r1", 0.1), ("gd_a", 0.2), ("gd_r", 0.05), ("r0", 0.3), ("l2c", 0.9))]
    claims = {c["claim"]: c["holds"] for c in orderings(table)}
    assert claims == {"R1 <= GD_a": True, "R1 <= GD_r": False, "R0 <= L2C": True}
    tied = [{**r, "failure_rate_mean": 1.0} if r["method"] in ("r0", "l2c") else r for r in table]
    ties = {c["claim"]: c["tie"] for c in orderings(tied)}  # power57: both fail everywhere
    assert ties == {"R1 <= GD_a": False, "R1 <= GD_r": False, "R0 <= L2C": True}


@pytest.mark.slow
def test_smoke_study_end_to_end(ray_cluster, isolated_project):
    """The smoke study of power14 x r1 x seeds 0, 1 is one sweep (tests/test_sweep.py checks only
    the sweep's table and arguments): cells as concurrent Ray tasks, one parent MLflow run per
    sweep with a nested run per cell, the sweep's table; then the study's figures, tables and
    results.md read back from MLflow, and a study that goes on runs only what it lacks."""
    from mlflow.tracking import MlflowClient

    from pipeline.config import load_config
    from pipeline.coordinator import run_experiment
    from pipeline.study import run_study
    from pipeline.study_report import write_report

    plan = load_study_plan("smoke", tasks=["power14"], methods=["r1"], seeds=[0, 1])
    out = isolated_project / "docs" / "results"
    folder = run_study(plan, report=False)
    record = json.loads((folder / "study.json").read_text())
    assert list(record["sweeps"]) == ["power14"] and record["wall_time_seconds"] > 0

    # the sweep: its table from the run summaries, nested MLflow runs, cells that are ordinary runs
    sweep = record["sweeps"]["power14"]
    table = pd.read_csv(sweep["sweep_dir"] + "/results.csv")
    assert list(table["method"]) == ["r1"]
    summaries = [json.loads((isolated_project / "runs" / "power14" /
                             f"{sweep['sweep_id']}-r1-s{seed}" / "summary.json").read_text())
                 for seed in (0, 1)]
    values = np.array([s["repaired"]["mean_cost"] for s in summaries])
    np.testing.assert_allclose(table.loc[0, "test_mean_cost_mean"], values.mean(), rtol=1e-6)
    np.testing.assert_allclose(table.loc[0, "test_mean_cost_std"], values.std(ddof=1), rtol=1e-6)
    assert all(s["mlflow"]["parent_run_id"] == sweep["mlflow_parent_run_id"] for s in summaries)
    client = MlflowClient(tracking_uri=f"sqlite:///{isolated_project / 'mlflow.db'}")
    parent = client.get_run(sweep["mlflow_parent_run_id"])
    assert parent.info.status == "FINISHED"
    assert parent.data.metrics["r1/test_failure_rate_mean"] == pytest.approx(
        table.loc[0, "test_failure_rate_mean"])
    children = client.search_runs([parent.info.experiment_id],
                                  filter_string=f"tags.mlflow.parentRunId = '{parent.info.run_id}'")
    assert sorted(c.data.tags["radium.run_id"] for c in children) == sorted(
        f"{sweep['sweep_id']}-r1-s{seed}" for seed in (0, 1))
    assert all(c.info.status == "FINISHED" for c in children)
    assert [m.step for m in client.get_metric_history(children[0].info.run_id, "tau")] == [1, 2, 3]
    assert {"results.csv", "cells.csv", "sweep.json"} <= {
        a.path for a in client.list_artifacts(parent.info.run_id)}
    direct = run_experiment(load_config("power14", [*plan.overrides["power14"], "method=r1", "seed=1",
                                                    "executor=local", "tracking.enabled=false",
                                                    "output.progress=false"]))
    np.testing.assert_allclose(summaries[1]["repaired"]["mean_cost"],
                               direct.summary["repaired"]["mean_cost"], rtol=1e-6)

    # the study's report, read back from MLflow
    write_report(folder, out_dir=out, runtime_trials=0)  # rollout timing: its own test below
    for name in ("comparison.png", "convergence.png"):
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    cells = pd.read_csv(out / "cells.csv")
    assert sorted(cells["seed"]) == [0, 1]
    sweep_cells = pd.read_csv(sweep["sweep_dir"] + "/cells.csv")
    # the report reads MLflow; the sweep wrote its own table from the run summaries: they agree
    np.testing.assert_allclose(sorted(cells["failure_rate"]),
                               sorted(sweep_cells["test_failure_rate"]), rtol=1e-6)
    results = pd.read_csv(out / "results.csv")
    assert results.loc[0, "seeds"] == 2
    assert 0.0 <= results.loc[0, "p99_cost_normalised_mean"] <= 1.0
    page = (out / "report.md").read_text()
    assert "![comparison](./comparison.png)" in page and "| power14 | R1 |" in page
    assert "| power14 | θ0 |" in page  # the initial policy's row
    assert not (out.parent / "results.md").exists()  # the hand-written docs page is never overwritten

    # going on with the same study runs only what it lacks (nothing here), in the same MLflow run
    again = run_study(plan, report=False, study_id=record["study_id"])
    assert again == folder
    run = client.get_run(record["mlflow_run_id"])
    assert run.info.status == "FINISHED" and run.data.params["overrides.power14"]
    with pytest.raises(ConfigError, match="resume: methods cannot change when resuming a study"):
        run_study(load_study_plan("smoke", tasks=["power14"], methods=["r0"], seeds=[0, 1]),
                  report=False, study_id=record["study_id"])


def test_rollout_timing_of_a_toy_task():
    import jax.numpy as jnp

    from envs.task import Task, blocks_from_sizes
    from pipeline.rollout_timing import time_rollouts

    calls = []

    def cost(theta, phi):
        calls.append(1)  # traced once per compiled function, not per call
        return jnp.sum((theta - phi) ** 2)

    toy = Task(name="toy", theta_dim=3, phi_dim=3, failure_level=1.0,
               theta_blocks=blocks_from_sizes([("t", 3, "", "")]),
               phi_blocks=blocks_from_sizes([("p", 3, "", "")]),
               init_theta=lambda key, n: jnp.zeros((n, 3)),
               sample_phi=lambda key, n: jnp.ones((n, 3)),
               theta_logprior=lambda t: 0.0, phi_logprior=lambda p: 0.0, cost=cost,
               simulate=lambda t, p: {})
    out = time_rollouts(toy, trials=20)
    assert out["trials"] == 20 and len(calls) <= 6  # traced at compile time, not per rollout
    for name in ("forward", "with_ad"):
        mean, std, median = out[name]
        assert 0 < median < 1.0 and mean > 0 and std >= 0


@pytest.mark.parametrize("runs_dir", [None, "elsewhere"])
def test_a_continued_study_resumes_its_interrupted_sweep(isolated_project, monkeypatch, runs_dir):
    """The study names each task's sweep before it starts it: Ctrl-C inside the sweep, then
    `--continue`, resumes that sweep (make sweep RESUME=...; tests/test_sweep.py runs one) instead
    of starting the task's grid again, also where the task's overrides move its runs elsewhere.
    The sweep itself is a stand-in here, no Ray."""
    import dataclasses

    import pipeline.sweep as sweep
    from pipeline.study import run_study
    from pipeline.sweep import SweepResult, sweep_header, write_tables

    calls = []

    def fake_sweep(task, methods, seeds, overrides, address=None, console=None, tags=None,
                   resume=None, sweep_id=None, resume_runs_dir=None):
        calls.append({"resume": resume, "sweep_id": sweep_id, "resume_runs_dir": resume_runs_dir})
        folder = isolated_project / (runs_dir or "runs") / task / (resume or sweep_id)
        write_tables(folder, [], sweep_header(resume or sweep_id, task, methods, seeds, overrides),
                     {"wall_time_seconds": 5.0 * len(calls)})
        if len(calls) == 1:
            raise KeyboardInterrupt
        return SweepResult(resume or sweep_id, folder, [], [], None)

    monkeypatch.setattr(sweep, "run_sweep", fake_sweep)
    plan = load_study_plan("smoke", tasks=["power14"], methods=["r1"], seeds=[0, 1])
    if runs_dir:
        plan = dataclasses.replace(plan, overrides={
            "power14": (*plan.overrides.get("power14", ()), f"output.runs_dir={runs_dir}")})
    with pytest.raises(KeyboardInterrupt):
        run_study(plan, report=False)
    (record_file,) = (isolated_project / "runs" / "study").glob("*/study.json")
    record = json.loads(record_file.read_text())
    assert record["sweeps"] == {} and record["resume"]["parts_done"] == []
    assert record["resume"]["parts_started"] == {"power14": calls[0]["sweep_id"]}
    run_study(plan, report=False, study_id=record["study_id"])
    assert calls[1]["resume"] == calls[0]["sweep_id"]
    assert calls[1]["resume_runs_dir"] == (runs_dir or "runs")
    record = json.loads(record_file.read_text())
    assert record["sweeps"]["power14"]["sweep_id"] == calls[0]["sweep_id"]
    assert record["resume"]["parts_started"] == {} and record["resume"]["parts_done"] == ["power14"]
    assert record["resume"]["status"] == "finished"
    assert record["sweeps"]["power14"]["wall_time_seconds"] == 10.0


def test_convergence_figure_reads_on_the_table_scale(tmp_path, monkeypatch):
    """Each curve's last point is the table's normalised p99 (mean over seeds), though the
    round-0 p99 lies far above every final one (it used to set the figure's own M)."""
    import pipeline.study_figures as figures
    from pipeline.study_report import task_normaliser

    cells = [{"task": "toy", "method": method, "seed": seed, "mean_cost": mean, "p99_cost": p99,
              "p99_history": [(0, 50.0), (1, p99 + 3.0), (2, p99)]}
             for method, seed, mean, p99 in (("r1", 0, 2.0, 6.0), ("r1", 1, 2.5, 8.0),
                                             ("gd_r", 0, 1.0, 4.0))]
    shown = []
    monkeypatch.setattr(figures, "_save", lambda fig, path: shown.append(fig) or path)
    figures.convergence_figure(cells, ["toy"], tmp_path / "c.png")
    lines = {line.get_label(): line.get_ydata() for line in shown[0].axes[0].get_lines()}
    norm = task_normaliser(cells)
    np.testing.assert_allclose(lines[figures.METHOD_LABELS["r1"]][-1], np.mean(norm(np.array([6.0, 8.0]))))
    np.testing.assert_allclose(lines[figures.METHOD_LABELS["gd_r"]][-1], norm(4.0))
    assert lines[figures.METHOD_LABELS["gd_r"]][0] > 1  # round 0 above the table's worst final p99


def test_vision_orderings_pair_seeds_and_name_the_verdict():
    from pipeline.study_report import theta0_row, vision_orderings

    def cell(method, seed, rate, initial):
        return {"task": "highway", "method": method, "seed": seed, "failure_rate": rate,
                "initial_failure_rate": initial, "initial_mean_cost": 1.0, "initial_p99_cost": 2.0,
                "test_set_size": 1000}

    rates = {"r1": (0.10, 0.20), "r0": (0.40, 0.50), "gd_a": (0.30, 0.30), "gd_r": (0.25, 0.25),
             "l2c": (0.30, 0.30)}
    cells = [cell(m, s, r[s], (0.3, 0.4)[s]) for m, r in rates.items() for s in (0, 1)]
    claims = {c["claim"]: c for c in vision_orderings(cells)}
    assert claims["V1: R1 < theta0"]["verdict"] == "holds"
    assert claims["V1: R1 < theta0"]["paired_differences"] == "-0.200 -0.200"
    assert claims["V1: R0 < theta0"]["verdict"] == "fails"  # 0.45 against 0.35
    assert claims["V2: R1 best (vs GD_r)"]["verdict"] == "holds"
    assert claims["V3: GD_a no better than L2C"]["verdict"] == "tie"
    assert claims["V4: R1 < theta0"]["verdict"] == "holds"
    row = theta0_row("highway", cells)
    assert row["failure_rate_mean"] == pytest.approx(0.35) and row["seeds"] == 2
    assert vision_orderings([dict(c, task="power14") for c in cells]) == []  # not a vision task


def test_a_vision_claim_inside_the_test_sets_noise_is_a_tie():
    from pipeline.study_report import sampling_noise, vision_orderings

    # two seeds of 1000 test samples at about 18 %: a 95 % interval of the difference is +-0.024
    assert sampling_noise(0.18, 0.18, 1000, 2) == pytest.approx(1.96 * np.sqrt(2 * 0.18 * 0.82 / 2000))

    def cell(method, seed, rate, size=1000):
        return {"task": "grasp_mug", "method": method, "seed": seed, "failure_rate": rate,
                "initial_failure_rate": 0.18, "test_set_size": size}

    close = [cell("r1", s, 0.175) for s in (0, 1)]  # 0.005 below theta0
    assert [(c["claim"], c["verdict"]) for c in vision_orderings(close)] == [("V1: R1 < theta0", "tie")]
    far = [cell("r1", s, 0.10) for s in (0, 1)] + [cell("gd_a", s, 0.30) for s in (0, 1)] \
        + [cell("l2c", s, 0.31) for s in (0, 1)]
    claims = {c["claim"]: c["verdict"] for c in vision_orderings(far)}
    assert claims["V1: R1 < theta0"] == "holds"
    assert claims["V3: GD_a no better than L2C"] == "tie"  # 0.01 apart
    worse = [dict(c, failure_rate=0.25) if c["method"] == "gd_a" else c for c in far]
    assert {c["claim"]: c["verdict"] for c in vision_orderings(worse)}["V3: GD_a no better than L2C"] == "fails"
    # the same 0.005 gap on test sets of 100000 samples is no longer noise
    assert vision_orderings([cell("r1", s, 0.175, 100_000) for s in (0, 1)])[0]["verdict"] == "holds"
