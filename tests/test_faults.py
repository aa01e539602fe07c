"""Runs that survive faults: a killed chain actor, a killed driver, SIGTERM (Ctrl-C's path), a
simulator that raises.

The slow and raising tasks (tests/plugins/fault_tasks.py) are power14 with a slow evaluation or a
simulator that raises, loaded in the driver and in every actor through $RADIUM_TASK_MODULES;
power14_slow computes exactly what power14 does, so every disturbed run is compared with an
undisturbed power14 run of the same config and seed (tolerances as in test_ray_executor: XLA may
vectorise a block differently).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import jax
import numpy as np
import psutil
import pytest

from pipeline.checkpoint import CHECKPOINT_FILE, CheckpointError, load_checkpoint
from pipeline.config import ConfigError, load_config
from pipeline.coordinator import resume_experiment, run_experiment
from pipeline.resume import ResumeError

ray = pytest.importorskip("ray")

from run_compare import assert_identical_runs, result_from_run_dir  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
PLUGIN = ROOT / "tests" / "plugins" / "fault_tasks.py"
ROUNDS = 6
# 4 chains in one actor per population: the kernel of test_ray_executor's 4-chain layout and of
# the sweep's and study's cells (an in-process executor with the actors' XLA flags), compiled once
FAULT = [f"rounds={ROUNDS}", "steps_per_round=3", "quench_rounds=2", "chains=4", "ray.chains_per_actor=4",
         "evaluation.test_set_size=64", "output.progress=false", "output.export_bundle=false"]


@pytest.fixture(scope="module")
def project(tmp_path_factory):
    mp = pytest.MonkeyPatch()
    root = tmp_path_factory.mktemp("faults")
    mp.setenv("RADIUM_PROJECT_DIR", str(root))
    mp.setenv("RADIUM_TASK_MODULES", str(PLUGIN))
    yield root
    mp.undo()


@pytest.fixture(scope="module")
def reference(project):
    """The undisturbed run: power14, in-process, tracking off."""
    return run_experiment(load_config("power14", FAULT + ["tracking.enabled=false"]))


def _config(task: str, *extra: str):
    return load_config("power14", FAULT + [f"task={task}", *extra])


def _checkpoint_round(run_dir: Path) -> int:
    try:
        return load_checkpoint(run_dir).round_index
    except CheckpointError:
        return -1


def _wait_for_round(find_run_dir, at_least: int, timeout: float = 240.0) -> Path:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        run_dir = find_run_dir()
        if run_dir is not None and _checkpoint_round(run_dir) >= at_least:
            return run_dir
        time.sleep(0.05)
    raise AssertionError(f"no checkpoint of round {at_least} within {timeout} s")


def _driver_chain_actors(driver_pid: int) -> dict[str, dict]:
    """The chain actors of the Ray job whose driver is process `driver_pid`, by actor id, from
    the cluster's GCS tables (no dashboard needed). Picking a victim by process name alone can hit
    an actor of another job whose process has not exited yet."""
    from ray._private.state import state

    jobs = {job["JobID"] for job in state.job_table() if job["DriverPid"] == driver_pid}
    return {actor_id: info for actor_id, info in state.actor_table(None).items()
            if info["JobID"] in jobs and info["ActorClassName"] == "ChainActor"}


def _alive(pid: int) -> bool:
    try:
        return psutil.Process(pid).status() != psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return False


def _wait_for_restart(run_dir: Path, driver: subprocess.Popen, timeout: float = 240.0):
    """The first checkpoint that counts an actor restart (a kill that lands after a round's call on
    that actor has returned is noticed by the next round's call)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and driver.poll() is None:
        try:
            checkpoint = load_checkpoint(run_dir)
        except CheckpointError:  # being replaced
            checkpoint = None
        if checkpoint is not None and checkpoint.extra.get("actor_restarts", 0) >= 1:
            return checkpoint
        time.sleep(0.05)
    raise AssertionError(f"the killed actor was not noticed (driver exit code {driver.poll()}, "
                         f"checkpoint of round {_checkpoint_round(run_dir)})")


def _mlflow_run(project: Path, run_id: str):
    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri=f"sqlite:///{project / 'mlflow.db'}")
    runs = client.search_runs([e.experiment_id for e in client.search_experiments()],
                              filter_string=f"tags.`radium.run_id` = '{run_id}'")
    assert len(runs) == 1, f"expected one MLflow run for {run_id}, got {len(runs)}"
    return client, runs[0]


def test_simulator_error_in_actor_ends_the_run(ray_cluster, project):
    from pipeline.ray_executor import ChainActorError

    config = _config("power14_raising", "executor=ray", "tracking.enabled=false")
    start = time.monotonic()
    with pytest.raises(ChainActorError, match=r"task power14_raising: .*FloatingPointError: power "
                                              r"flow diverged"):
        run_experiment(config, run_id="raising")
    assert time.monotonic() - start < 120  # an error, not a hang
    assert not (project / "runs" / "power14_raising" / "raising" / "summary.json").exists()


def _start_driver(project: Path, *args: str) -> subprocess.Popen:
    """`python -m pipeline experiment <args>` in a child process on the session's Ray."""
    env = {**os.environ, "RADIUM_PROJECT_DIR": str(project), "RADIUM_TASK_MODULES": str(PLUGIN),
           "RAY_ADDRESS": ray.get_runtime_context().gcs_address,
           # the session's compilation cache, not one in the throw-away project folder: the
           # driver and its actors load the kernels that earlier tests compiled
           "RADIUM_JAX_CACHE_DIR": jax.config.jax_compilation_cache_dir}
    # A shell starts background jobs with SIGINT ignored, and an ignored signal stays ignored
    # across exec: the driver would never see Ctrl-C when the suite itself runs in the background
    # (`make test &`, some CI runners). A handled signal is reset to the default at exec, so the
    # child starts with Python's usual KeyboardInterrupt handler.
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        return subprocess.Popen([sys.executable, "-m", "pipeline", "experiment", *args], cwd=ROOT,
                                env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    finally:
        signal.signal(signal.SIGINT, previous)


def _only_run_dir(root: Path):
    dirs = [p for p in root.glob("*") if p.is_dir()] if root.exists() else []
    return dirs[0] if len(dirs) == 1 else None


def test_killed_actor_ctrl_c_killed_driver_then_resume(ray_cluster, tmp_path, monkeypatch, reference):
    """One run, disturbed three times (each driver start and each actor restart costs seconds of
    CPU, so one run takes all the faults):
    1. SIGKILL of one of the run's chain actors (found through its job, not by process name) after
       round 1: Ray restarts it, the coordinator re-seeds it from the last completed round and runs
       that round again (counted in the checkpoint, which the test waits for).
    2. SIGTERM (`kill`, `timeout`, a stopped RayJob), which the CLI turns into Ctrl-C's SIGINT: the
       driver exits 130 naming RESUME=<run_id>, its chain actors stop, MLflow says KILLED.
    3. `--resume` in a new driver on Ray, SIGKILLed at least one round later (no clean-up at all).
    4. `--resume` again, here in-process (the executor may change on resume): the run ends as if
       never disturbed, in the same MLflow run, each round logged exactly once."""
    root = tmp_path / "runs" / "power14_slow"
    driver = _start_driver(tmp_path, "power14", *FAULT, "task=power14_slow", "executor=ray")
    run_dir = _wait_for_round(lambda: _only_run_dir(root), 1)
    # the driver waits while the actor dies (a round lasts under a second here: without the pause the
    # run could end before any call reaches the killed actor), then goes on as if it had not
    driver.send_signal(signal.SIGSTOP)
    try:
        paused_at = _checkpoint_round(run_dir)
        actors = _driver_chain_actors(driver.pid)
        # one actor: the four chains of both populations (chains_per_actor=4)
        assert len(actors) == 1 and all(a["State"] == "ALIVE" for a in actors.values()), actors
        victim_id = min(actors)
        victim = psutil.Process(actors[victim_id]["Pid"])
        victim.kill()
        deadline = time.monotonic() + 30
        while _alive(victim.pid) and time.monotonic() < deadline:
            time.sleep(0.02)
        assert not _alive(victim.pid), "SIGKILL did not end the actor's process"
    finally:
        driver.send_signal(signal.SIGCONT)
    noticed = _wait_for_restart(run_dir, driver)
    # the first call after the pause meets the dead actor (its round, or the next one if that round's
    # call had already returned)
    assert noticed.round_index <= paused_at + 2, (paused_at, noticed.round_index)
    restarted = _driver_chain_actors(driver.pid)[victim_id]
    assert restarted["NumRestarts"] >= 1 and restarted["Pid"] != victim.pid, restarted
    pids = {info["Pid"] for info in actors.values()} | {restarted["Pid"]}
    driver.send_signal(signal.SIGTERM)
    _, stderr = driver.communicate(timeout=60)
    assert driver.returncode == 130, stderr[-2000:]
    assert f"RESUME={run_dir.name}" in stderr
    assert load_checkpoint(run_dir).extra["actor_restarts"] >= 1
    deadline = time.monotonic() + 30
    while any(map(_alive, pids)) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not [pid for pid in pids if _alive(pid)], "chain actors outlived SIGTERM"
    _, run = _mlflow_run(tmp_path, run_dir.name)
    assert run.info.status == "KILLED"
    stopped_at = _checkpoint_round(run_dir)
    assert noticed.round_index <= stopped_at < ROUNDS - 1, \
        f"SIGTERM took effect only after round {stopped_at}"

    driver = _start_driver(tmp_path, "power14_slow", "--resume", run_dir.name, "--no-progress")
    try:
        _wait_for_round(lambda: run_dir, stopped_at + 1)
    finally:
        driver.kill()
        driver.communicate(timeout=30)
    killed_at = _checkpoint_round(run_dir)
    assert stopped_at < killed_at < ROUNDS and not (run_dir / "summary.json").exists()

    from pipeline.cli import main

    monkeypatch.setenv("RADIUM_PROJECT_DIR", str(tmp_path))
    assert main(["experiment", "power14_slow", "--resume", run_dir.name, "--no-progress",
                 "executor=local"]) == 0
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["resumed_from_round"] == killed_at and summary["executor"] == "local"
    client, run = _mlflow_run(tmp_path, run_dir.name)
    assert run.info.status == "FINISHED"
    steps = [m.step for m in client.get_metric_history(run.info.run_id, "tau")]
    assert sorted(steps) == list(range(1, ROUNDS + 1))  # every round once, none twice
    assert_identical_runs(result_from_run_dir(run_dir), reference, "resumed after a fault")


def test_resume_refuses_what_would_change_the_result(project, reference):
    with pytest.raises(ResumeError, match="already finished"):
        resume_experiment(reference.run_id, task="power14")
    run_dir = reference.run_dir
    (run_dir / "summary.json").rename(run_dir / "summary.json.bak")
    try:
        with pytest.raises(ConfigError, match="seed cannot change when resuming"):
            resume_experiment(reference.run_id, ["seed=3"], task="power14")
        with pytest.raises(ResumeError, match="no run 'nope' of task power14"):
            resume_experiment("nope", task="power14")
    finally:
        (run_dir / "summary.json.bak").rename(run_dir / "summary.json")
    assert (run_dir / CHECKPOINT_FILE).exists()


def test_a_run_kept_elsewhere_without_its_mlflow_store_resumes(project):
    """output.runs_dir=... says where to look (a retried sweep cell passes its own). A run whose
    MLflow run is gone gets an error naming the way out, tracking.enabled=false, and resume
    accepts it: both change where the run is and logs, not what it computes."""
    elsewhere = project / "elsewhere"
    done = run_experiment(load_config("power14", FAULT + [
        "executor=local", f"output.runs_dir={elsewhere}", f"tracking.uri=sqlite:///{project / 'a.db'}"]))
    assert done.run_dir.parent.parent == elsewhere
    (done.run_dir / "summary.json").unlink()  # as if stopped after its last checkpoint
    with pytest.raises(ResumeError, match="no run"):
        resume_experiment(done.run_id, task="power14")
    there = [f"output.runs_dir={elsewhere}", f"tracking.uri=sqlite:///{project / 'empty.db'}"]
    with pytest.raises(ConfigError, match="pass tracking.enabled=false to resume without it"):
        resume_experiment(done.run_id, there, task="power14")
    resumed = resume_experiment(done.run_id, there + ["tracking.enabled=false"], task="power14")
    assert resumed.run_dir == done.run_dir and (done.run_dir / "summary.json").exists()
    np.testing.assert_array_equal(resumed.final_theta, done.final_theta)


def test_a_resumed_sweep_cell_records_its_whole_run(project):
    """A sweep cell logs through a RecordingTracker that the sweep's driver replays into a new
    nested MLflow run. When the cell resumes (a retried worker, a resumed sweep), that recorder
    starts empty: it must get the params, the initial test metrics and every checkpointed round,
    as an undisturbed cell's does."""
    from pipeline.tracking import RecordingTracker

    first = RecordingTracker()
    done = run_experiment(load_config("power14", FAULT + ["executor=local"]), tracker=first)
    (done.run_dir / "summary.json").unlink()  # as if stopped after its last checkpoint
    again = RecordingTracker()
    resume_experiment(done.run_id, task="power14", tracker=again)
    assert again.params == first.params
    assert [step for metrics, step in again.metric_rows if "tau" in metrics] == list(range(1, ROUNDS + 1))
    assert [step for metrics, step in again.metric_rows if "test/failure_rate" in metrics][0] == 0
