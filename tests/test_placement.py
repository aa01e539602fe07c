"""A chain's result does not depend on where it runs: local, ray auto and one chain per actor agree
bit for bit, with adapted step sizes, on power14 and, with RADIUM_TEST_HEAVY=1, on two camera
tasks (every executor calls the same one-chain kernel: pipeline.per_chain).

highway's runs are CLI processes with XLA's default optimisation (the suite's fast-compile flags
make its rollouts several times slower to run): the local one with the chain actors' XLA flags,
so the actors of the two Ray runs (each on a local Ray of its own) load its compiled kernels from
the shared persistent cache instead of compiling them again (the cache key includes XLA_FLAGS).
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
from run_compare import assert_identical_runs, result_from_run_dir

from pipeline.config import load_config
from pipeline.coordinator import run_experiment

pytest.importorskip("ray")

from conftest import TEST_XLA_FLAGS  # noqa: E402
from pipeline.ray_executor import ACTOR_XLA_FLAGS, driver_cache_dir  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
# 3 chains on 2 CPUs: ray auto holds them as blocks of 2 and 1, ray 1 as three actors, local in
# one process on a thread per core
TINY = ["rounds=2", "steps_per_round=2", "chains=3", "quench_rounds=1", "evaluation.test_set_size=8",
        "evaluation.test_every=1", "tracking.enabled=false", "output.progress=false"]
LAYOUTS = {"local": ["executor=local"], "ray auto": ["executor=ray", "ray.chains_per_actor=auto"],
           "ray 1": ["executor=ray", "ray.chains_per_actor=1"]}
IN_SUBPROCESSES = {"highway"}
# highway's rollouts cost seconds: one step per round is enough to meet accept/reject decisions
EXTRA = {"highway": ["steps_per_round=1"]}


def _cli_run(task: str, project: Path, layout: list[str], env: dict) -> object:
    """One run of `python -m pipeline experiment` in its own process; its RunResult."""
    before = set((project / "runs" / task).glob("*")) if (project / "runs" / task).exists() else set()
    subprocess.run([sys.executable, "-m", "pipeline", "experiment", task, "--no-progress", *TINY,
                    *EXTRA.get(task, []), *layout], cwd=ROOT, env=env, check=True,
                   stdout=subprocess.DEVNULL)
    (run_dir,) = set((project / "runs" / task).glob("*")) - before
    return result_from_run_dir(run_dir)


def _runs(task: str, project: Path) -> dict:
    if task not in IN_SUBPROCESSES:
        return {name: run_experiment(load_config(task, TINY + layout)) for name, layout in LAYOUTS.items()}
    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}
    env.update({"RADIUM_PROJECT_DIR": str(project), "RADIUM_JAX_CACHE_DIR": driver_cache_dir(),
                "XLA_FLAGS": env.get("XLA_FLAGS", "").replace(TEST_XLA_FLAGS, "").strip()})
    env_local = {**env, "XLA_FLAGS": f"{env['XLA_FLAGS']} {ACTOR_XLA_FLAGS}".strip()}
    return {name: _cli_run(task, project, layout, env_local if name == "local" else env)
            for name, layout in LAYOUTS.items()}


# the camera tasks' three runs compile their networks' kernels in every actor: minutes on 2
# cores, too long for `make test`'s 15; RADIUM_TEST_HEAVY=1 runs them
HEAVY = pytest.mark.skipif(os.environ.get("RADIUM_TEST_HEAVY") != "1",
                           reason="a camera task's placement check takes minutes: RADIUM_TEST_HEAVY=1 runs it")


@pytest.mark.parametrize("task", ["power14", pytest.param("grasp_box", marks=HEAVY),
                                  pytest.param("highway", marks=HEAVY)])
def test_local_and_ray_layouts_give_identical_runs(ray_cluster, tmp_path, monkeypatch, task):
    monkeypatch.setenv("RADIUM_PROJECT_DIR", str(tmp_path))
    start = time.perf_counter()
    runs = _runs(task, tmp_path)
    seconds = time.perf_counter() - start
    assert runs["local"].summary["step_sizes"]["repair"]["mode"] == "auto"  # adapted, not fixed
    assert runs["ray 1"].summary["timing"]["executor_startup"]["actors"] == 3
    for name in ("ray auto", "ray 1"):
        assert_identical_runs(runs[name], runs["local"], f"{task} {name} against local")
    print(f"{task} ({seconds:.0f} s): " + ", ".join(
        f"{name} failure rate {run.summary['repaired']['failure_rate']:.3f} mean cost "
        f"{run.summary['repaired']['mean_cost']:.6g} chain {run.summary['final_policy_chain']}"
        for name, run in runs.items()))
