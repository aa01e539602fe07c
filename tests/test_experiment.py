"""End to end on power14 with a small config: run folder, Parquet files, MLflow run, determinism."""

import json

import mlflow
import numpy as np
import pytest
from mlflow.tracking import MlflowClient

from hardware_export import read_failure_set, read_policy
from pipeline.cli import main
from pipeline.config import load_config
from pipeline.coordinator import run_experiment
from radium_core.evaluation import repair_verdict

SMALL = ["executor=local", "rounds=4", "steps_per_round=3", "chains=4", "quench_rounds=1",
         "evaluation.test_set_size=64", "output.progress=false"]


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    root = tmp_path_factory.mktemp("project")
    mp = pytest.MonkeyPatch()
    mp.setenv("RADIUM_PROJECT_DIR", str(root))
    try:
        config = load_config("power14", SMALL)
        yield root, config, run_experiment(config)
    finally:
        mp.undo()


def test_run_folder_and_summary(small_run):
    root, config, result = small_run
    run_dir = root / "runs" / "power14" / result.run_id
    assert result.run_dir == run_dir
    summary = json.loads((run_dir / "summary.json").read_text())
    for part in ("initial", "repaired"):
        m = summary[part]
        assert set(m) >= {"failure_rate", "failure_rate_ci", "mean_cost", "p99_cost", "max_cost"}
        lo, hi = m["failure_rate_ci"]
        assert 0 <= lo <= m["failure_rate"] <= hi <= 1
        assert np.isfinite(m["mean_cost"]) and m["max_cost"] >= m["p99_cost"]
    assert summary["config"]["rounds"] == 4 and summary["seed"] == 0
    assert summary["versions"]["jax"] and summary["versions"]["mlflow"]
    assert summary["conv_passes"] == "xla_cpu"  # the convolution passes the run's networks used
    assert summary["wall_time_seconds"] > 0
    assert summary["repair_verdict"] == repair_verdict(summary["initial"], summary["repaired"])
    assert not list(run_dir.glob(".*tmp"))


def test_parquet_outputs_match_result(small_run):
    _, config, result = small_run
    theta, meta = read_policy(result.run_dir / "policy.parquet")
    np.testing.assert_array_equal(theta, result.final_theta)
    assert theta.shape == (32,) and meta["radium.task"] == "power14"
    failures, fmeta = read_failure_set(result.run_dir / "failures.parquet")
    np.testing.assert_array_equal(failures["phi"], result.final_phis)
    assert failures["phi"].shape == (4, 20) and np.all(np.isfinite(failures["cost"]))
    assert float(fmeta["radium.failure_level"]) == 4.0


def test_mlflow_run_has_params_metrics_artifacts(small_run):
    root, config, result = small_run
    mlflow_info = result.summary["mlflow"]
    client = MlflowClient(tracking_uri=f"sqlite:///{root / 'mlflow.db'}")
    run = client.get_run(mlflow_info["run_id"])
    assert run.info.status == "FINISHED"
    assert run.data.tags["repair_verdict"] == result.summary["repair_verdict"]["verdict"]
    assert run.data.params["repair.step_size"] == "auto" and run.data.params["chains"] == "4"
    assert run.data.params["repair.initial_step_size"] == "1e-06"
    tau = client.get_metric_history(run.info.run_id, "tau")
    assert [m.step for m in tau] == [1, 2, 3, 4]
    assert len(client.get_metric_history(run.info.run_id, "test/failure_rate")) == 5  # round 0..4
    for key in ("repair/acceptance_rate", "predict/mean_logdensity", "repair/grad_norm",
                "final/repaired/failure_rate"):
        assert key in run.data.metrics
    artifacts = {a.path for a in client.list_artifacts(run.info.run_id)}
    assert {"summary.json", "policy.parquet", "failures.parquet"} <= artifacts


def test_same_seed_same_result(small_run, isolated_project):
    _, config, result = small_run
    again = run_experiment(config.__class__(**{**config.__dict__,
                                               "tracking": config.tracking.__class__(enabled=False)}))
    np.testing.assert_array_equal(again.final_theta, result.final_theta)
    np.testing.assert_array_equal(again.final_phis, result.final_phis)


def test_cli_bad_input_exits_before_work(isolated_project, capsys):
    assert main(["experiment", "power14", "rounds=0"]) == 2
    assert "rounds must be > 0" in capsys.readouterr().err
    assert main(["experiment", "power99"]) == 2
    assert "known tasks" in capsys.readouterr().err
    assert not (isolated_project / "runs").exists() and not (isolated_project / "mlflow.db").exists()
    with pytest.raises(SystemExit):
        main(["experiment", "power14", "--method", "sgd"])
    with pytest.raises(SystemExit):
        main(["experiment", "power14", "--seed", "3", "--frobnicate"])


def test_cli_overrides_after_options(capsys):
    # the Makefile's order: `experiment TASK --method M --seed S --executor E ARGS`
    assert main(["experiment", "power57", "--method", "r0", "--seed", "3", "--executor", "local",
                 "rounds=5", "--print-config"]) == 0
    out = capsys.readouterr().out
    assert "rounds: 5" in out and "method: r0" in out and "seed: 3" in out
    with pytest.raises(SystemExit):  # not a silent start of the resumed run
        main(["experiment", "power57", "--resume", "some-run", "--print-config"])
    assert "--print-config shows a new run's config" in capsys.readouterr().err


def test_the_run_records_the_code_it_started_with(isolated_project, monkeypatch):
    """summary.json's git is read at the run's start: a commit made while a long run goes on is
    not its code (it used to be read when the outputs were written, at the end)."""
    import hardware_export.provenance as provenance
    from toy_task import register_toy_task

    revisions = iter(["started-with", "committed-meanwhile"])
    monkeypatch.setattr(provenance, "git_revision", lambda: next(revisions, "committed-meanwhile"))
    config = load_config("power14", SMALL + [f"task={register_toy_task()}", "method=gd_r",
                                             "tracking.enabled=false"])
    result = run_experiment(config)
    assert result.summary["git"] == "started-with" and result.summary["git_resumed"] is None
    _, meta = read_policy(result.run_dir / "policy.parquet")
    assert meta["radium.git"] == "started-with"


def test_a_simulator_that_returns_nan_ends_the_run_with_a_clear_error(isolated_project):
    """A NaN cost names the task, the quantity and the entries, and leaves no complete run."""
    import jax.numpy as jnp

    from envs import register_task
    from pipeline.evaluator import SimulationError
    from toy_task import small_gaussian_task

    register_task("toy_nan", lambda: small_gaussian_task(
        "toy_nan", lambda theta, phi: jnp.where(phi[0] > 0, jnp.nan, jnp.sum(phi ** 2)), 6.0))
    config = load_config("power14", SMALL + ["task=toy_nan", "method=gd_r", "tracking.enabled=false"])
    with pytest.raises(SimulationError, match=r"task toy_nan: non-finite test-set cost of the "
                                              r"initial policy at round 0 \(entries \[\d+"):
        run_experiment(config, run_id="nan")
    assert not (isolated_project / "runs" / "toy_nan" / "nan" / "summary.json").exists()


def test_a_nan_predicted_failure_cost_is_refused_before_it_is_written(isolated_project, monkeypatch):
    """The failure set's costs are checked like the test set's: a NaN never reaches
    failures.parquet, the metrics or summary.json."""
    from pipeline.evaluator import PolicyEvaluator, SimulationError
    from toy_task import register_toy_task

    real_costs = PolicyEvaluator.costs

    def costs_with_a_nan_failure(self, theta, phis, test_phis):
        failure_costs, test_costs = real_costs(self, theta, phis, test_phis)
        return np.where(np.arange(failure_costs.size) == 2, np.nan, failure_costs), test_costs

    monkeypatch.setattr(PolicyEvaluator, "costs", costs_with_a_nan_failure)
    config = load_config("power14", SMALL + [f"task={register_toy_task()}", "method=gd_r",
                                             "evaluation.test_every=1", "tracking.enabled=false"])
    with pytest.raises(SimulationError, match=r"task toy_quadratic: non-finite predicted-failure "
                                              r"cost at round 1 \(entries \[2\]\)"):
        run_experiment(config, run_id="nan")
    run_dir = isolated_project / "runs" / "toy_quadratic" / "nan"
    assert not (run_dir / "summary.json").exists() and not (run_dir / "failures.parquet").exists()


@pytest.mark.parametrize("method", ["r0", "gd_a", "gd_r", "l2c"])
def test_every_method_runs(method, isolated_project):
    """Every method through the whole pipeline, on the toy task (r1 is small_run's, on power14)."""
    from envs import make_task
    from radium_core.keys import init_keys
    from toy_task import register_toy_task

    config = load_config("power14", SMALL + [f"task={register_toy_task()}", f"method={method}",
                                             "tracking.enabled=false"])
    result = run_experiment(config)
    assert np.all(np.isfinite(result.final_theta)) and result.summary["config"]["method"] == method
    theta0 = np.asarray(make_task("toy_quadratic").init_theta(init_keys(0).init_theta, 4))
    phis0 = np.asarray(make_task("toy_quadratic").sample_phi(init_keys(0).init_phi, 4))
    failures, _ = read_failure_set(result.run_dir / "failures.parquet")
    if method == "gd_r":  # no prediction: the failures are the initial prior draws
        np.testing.assert_array_equal(result.final_phis, phis0)
        assert np.all(np.isnan(failures["logdensity"]))  # none was computed
    else:
        assert not np.array_equal(result.final_phis, phis0)
        assert np.all(np.isfinite(failures["logdensity"]))
    assert not np.array_equal(result.final_theta, theta0[result.summary["final_policy_chain"]])


def test_ctrl_c_during_an_mlflow_write_waits_for_the_write(tmp_path):
    """A Ctrl-C inside an SQLite write could leave the connection holding the database lock, and
    the run's `end("KILLED")` then failed with "database is locked" (seen in CI): the tracker
    holds the signal until its write is done, then raises."""
    import os
    import signal

    from pipeline.tracking import MlflowTracker

    tracker = MlflowTracker(f"sqlite:///{tmp_path / 'mlflow.db'}", "ctrl-c", "run", {})
    real_log_batch = tracker._client.log_batch

    def log_batch_hit_by_ctrl_c(*args, **kwargs):
        os.kill(os.getpid(), signal.SIGINT)  # delivered at once to the main thread's handler
        return real_log_batch(*args, **kwargs)

    tracker._client.log_batch = log_batch_hit_by_ctrl_c
    # a driver's handler (an xdist worker ignores SIGINT, and an ignored Ctrl-C stays ignored)
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        with pytest.raises(KeyboardInterrupt):
            tracker.log_metrics({"tau": 0.5}, step=1)
        assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    finally:
        signal.signal(signal.SIGINT, previous)
    tracker.end("KILLED")
    client = MlflowClient(tracking_uri=tracker.uri)
    assert [m.step for m in client.get_metric_history(tracker.run_id, "tau")] == [1]
    assert client.get_run(tracker.run_id).info.status == "KILLED"


_OPEN_AT_ONCE = """
import sys
import mlflow.tracking  # imported before the common start, so the four opens do meet
from pipeline.tracking import open_client
print("ready", flush=True)
sys.stdin.readline()  # the common start: the parent's "go", once all four are ready
client = open_client(sys.argv[1])
client.create_experiment(sys.argv[2])
"""


def test_first_opens_of_a_fresh_sqlite_store_at_once_leave_it_usable(tmp_path):
    """Two `make experiment` on a fresh checkout both create and migrate mlflow.db; unlocked,
    4 of 4 simultaneous first opens failed and left the database half-migrated for good."""
    import subprocess
    import sys

    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    procs = [subprocess.Popen([sys.executable, "-c", _OPEN_AT_ONCE, uri, f"e{i}"],
                              stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                              stderr=subprocess.STDOUT, text=True)
             for i in range(4)]
    assert [p.stdout.readline().strip() for p in procs] == ["ready"] * 4
    for p in procs:  # as close to one instant as four pipe writes get
        p.stdin.write("go\n")
        p.stdin.flush()
    outputs = [p.communicate(timeout=120)[0] for p in procs]
    assert [p.returncode for p in procs] == [0] * 4, "\n".join(o[-2000:] for o in outputs)
    names = {e.name for e in MlflowClient(tracking_uri=uri).search_experiments()}
    assert {"e0", "e1", "e2", "e3"} <= names


def test_metrics_mlflow_cannot_store_are_left_out_nan_quietly_inf_with_a_warning(capsys):
    """NaN means "not measured" (a round without test figures) and is skipped quietly; an
    infinite cost is a result, so its absence from MLflow is said (rounds.csv keeps it)."""
    from pipeline.tracking import _loggable

    kept = dict(_loggable({"a": 1.5, "b": float("nan"), "c": float("inf"), "d": None, "e": 2}, 3))
    assert kept == {"a": 1.5, "e": 2.0}
    err = capsys.readouterr().err
    assert "warning: MLflow cannot store c = inf (step 3)" in err and " b " not in err


def test_a_failure_while_drawing_the_views_leaves_a_run_that_resumes(isolated_project, monkeypatch):
    """summary.json marks a complete run folder, so the views are written before it: a view that
    fails leaves an incomplete run with its checkpoint, which resume finishes."""
    import pipeline.views as views
    from pipeline.coordinator import resume_experiment
    from toy_task import register_toy_task

    drawn = []

    def failing_views(*args, **kwargs):
        raise RuntimeError("the renderer broke")

    monkeypatch.setattr(views, "has_camera", lambda task: True)
    monkeypatch.setattr(views, "write_run_views", failing_views)
    config = load_config("power14", SMALL + [f"task={register_toy_task()}", "method=gd_r",
                                             "tracking.enabled=false"])
    with pytest.raises(RuntimeError, match="the renderer broke"):
        run_experiment(config, run_id="views")
    run_dir = isolated_project / "runs" / "toy_quadratic" / "views"
    assert (run_dir / "checkpoint.npz").exists() and not (run_dir / "summary.json").exists()
    monkeypatch.setattr(views, "write_run_views", lambda *args: drawn.append(args[0]))
    result = resume_experiment("views", [])
    assert drawn == [run_dir] and result.summary["resumed_from_round"] == config.rounds
    assert (run_dir / "summary.json").exists()


@pytest.mark.parametrize("interrupt_at", ["initial evaluation", "round 2"])
def test_ctrl_c_names_the_run_to_resume(isolated_project, monkeypatch, capsys, interrupt_at):
    """The run id, folder and checkpoint exist before anything compiles, so a Ctrl-C at any point
    after set-up names the run to resume; one stopped in its initial evaluation starts over from
    round 0 with the same run id and ends as an uninterrupted run does."""
    from pipeline.coordinator import resume_experiment
    from pipeline.evaluator import PolicyEvaluator
    from toy_task import register_toy_task

    real_costs, calls = PolicyEvaluator.costs, []

    def costs_then_ctrl_c(self, *args):
        calls.append(1)
        if interrupt_at == "initial evaluation" or len(calls) == 3:  # the initial one, round 1, 2
            raise KeyboardInterrupt
        return real_costs(self, *args)

    monkeypatch.setattr(PolicyEvaluator, "costs", costs_then_ctrl_c)
    args = ["experiment", "power14", *SMALL, f"task={register_toy_task()}", "method=gd_r",
            "evaluation.test_every=1", "tracking.enabled=false", "output.export_bundle=false"]
    assert main(args) == 130
    err = capsys.readouterr().err
    (run_dir,) = (isolated_project / "runs" / "toy_quadratic").iterdir()
    round_index = 0 if interrupt_at == "initial evaluation" else 1
    assert (f"interrupted after round {round_index}; continue it with "
            f"`make experiment TASK=toy_quadratic RESUME={run_dir.name}`") in err
    monkeypatch.setattr(PolicyEvaluator, "costs", real_costs)
    resumed = resume_experiment(run_dir.name, [])
    assert resumed.run_id == run_dir.name and resumed.summary["resumed_from_round"] == round_index
    import pandas as pd

    assert list(pd.read_csv(run_dir / "rounds.csv")["round"]) == [1, 2, 3, 4]  # each round once


def test_resuming_a_run_its_killed_driver_left_running_marks_it_killed_first(tmp_path):
    """A driver killed outright (SIGKILL, a lost machine) cannot end its MLflow run: the run stays
    RUNNING. Resuming it marks it KILLED (kept as the radium.previous_session tag), then RUNNING
    again until the resumed run ends it."""
    from pipeline.tracking import MlflowTracker

    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    killed = MlflowTracker(uri, "killed", "run", {})  # never ended, as by a killed driver
    client = MlflowClient(tracking_uri=uri)
    resumed = MlflowTracker(uri, "killed", "run", {}, resume_run_id=killed.run_id)
    run = client.get_run(killed.run_id)
    assert run.info.status == "RUNNING" and run.data.tags["radium.previous_session"] == "KILLED"
    resumed.end("FINISHED")
    assert client.get_run(killed.run_id).info.status == "FINISHED"
    interrupted = MlflowTracker(uri, "killed", "other", {})
    interrupted.end("KILLED")  # a Ctrl-C ends its run KILLED itself
    MlflowTracker(uri, "killed", "other", {}, resume_run_id=interrupted.run_id)
    assert client.get_run(interrupted.run_id).data.tags["radium.previous_session"] == "KILLED"
