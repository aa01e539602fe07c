"""executor=ray and `make sweep` on a Ray cluster of several nodes: placement, results, a lost node.

The cluster is ray.cluster_utils.Cluster on this machine: a head with no CPUs (the driver's node,
as in docs/cluster.md) and two worker nodes of one CPU each, told apart by a custom resource
(node_a, node_b). The driver joins it with ray.init(address=...), which the executor and the
sweep leave alone. The runs are test_ray_executor's tiny fixed-step power14 configs with one
chain per actor (each actor holds that chain of both populations), and SPREAD scheduling puts
the two actors on different nodes.

The tests share one cluster and run in file order: the node-loss test removes a node, so it
comes last. The actors' CPU shares leave room for a lost node's actors on the nodes left
(pipeline.ray_executor.actor_num_cpus); the test checks that before it removes anything, so a
layout without that room fails at once (ActorsCannotFit) rather than wait for a CPU that never comes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import pandas as pd
import pytest

from pipeline.config import load_config
from pipeline.coordinator import run_experiment

ray = pytest.importorskip("ray")

from run_compare import assert_identical_runs, module_project  # noqa: E402
from test_ray_executor import FIXED_STEPS, SMALL  # noqa: E402

WORKERS = ("a", "b")  # one CPU each, custom resource node_<name>
RAY_RUN = SMALL + FIXED_STEPS + ["chains=2", "executor=ray", "ray.chains_per_actor=1"]
LOCAL_RUN = SMALL + FIXED_STEPS + ["chains=2"]  # executor=local
SWEEP = ("rounds=3", "steps_per_round=3", "quench_rounds=1", "chains=4",
         "evaluation.test_set_size=64")  # test_sweep's grid settings: kernels the suite shares


@dataclass
class Nodes:
    cluster: object  # ray.cluster_utils.Cluster
    workers: dict  # worker name -> its ray._private.node.Node
    names: dict  # Ray node id -> "head", "a" or "b"

    def name_of(self, node_id: str) -> str:
        return self.names.get(node_id, node_id)


project = module_project("multinode")


@pytest.fixture(scope="module")
def cluster(project):
    """The three-node cluster, the driver connected to it; shut down after the module."""
    from ray.cluster_utils import Cluster

    from pipeline.ray_executor import LOCAL_RAY_SYSTEM_CONFIG

    # tests/conftest.py shuts the other Ray modules' shared local Ray down before this module
    assert not ray.is_initialized(), "another Ray is up in this process"
    cluster = Cluster(initialize_head=True, enable_token_auth=False, head_node_args={
        "num_cpus": 0, "include_dashboard": False, "_system_config": LOCAL_RAY_SYSTEM_CONFIG})
    try:
        nodes = {name: cluster.add_node(num_cpus=1, resources={f"node_{name}": 1}) for name in WORKERS}
        cluster.wait_for_nodes()
        ray.init(address=cluster.address)
        names = {n["NodeID"]: next((w for w in WORKERS if f"node_{w}" in n["Resources"]), "head")
                 for n in ray.nodes() if n["Alive"]}
        assert sorted(names.values()) == ["a", "b", "head"] and ray.cluster_resources()["CPU"] == 2
        yield Nodes(cluster, nodes, names)
    finally:
        ray.shutdown()
        cluster.shutdown()


@dataclass
class Observed:
    """What a run's hook saw: its executor, and per logged round the node (by name) of every actor."""

    executor: object = None
    nodes: dict = field(default_factory=dict)  # round -> {population: [worker name per actor]}


def _run_with_hook(config, cluster: Nodes, on_round=None):
    """run_experiment, watching its executor: after each round is logged (round i is logged while
    round i+1 runs), the actors' nodes are recorded and on_round(round, observed) is called."""
    import pipeline.coordinator as coordinator
    from pipeline.tracking import RecordingTracker

    seen = Observed()
    make_executor = coordinator.make_executor

    def watched(*args, **kwargs):
        seen.executor = make_executor(*args, **kwargs)
        return seen.executor

    class Hook(RecordingTracker):
        def log_metrics(self, metrics, step=None):
            super().log_metrics(metrics, step)
            if "tau" in metrics:  # a round's row
                seen.nodes[step] = {pop: [cluster.name_of(n) for n in ids]
                                    for pop, ids in seen.executor.actor_nodes().items()}
                if on_round is not None:
                    on_round(step, seen)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(coordinator, "make_executor", watched)
        return run_experiment(config, tracker=Hook()), seen


@pytest.fixture(scope="module")
def local_run(project):
    return run_experiment(load_config("power14", LOCAL_RUN))


@pytest.fixture(scope="module")
def ray_run(cluster):
    return _run_with_hook(load_config("power14", RAY_RUN), cluster)


def test_actors_spread_over_both_worker_nodes(ray_run):
    result, seen = ray_run
    assert result.summary["timing"]["executor_startup"]["actors"] == 2
    assert sorted(seen.nodes) == [1, 2, 3]
    for step, nodes in seen.nodes.items():  # every round: one actor on each worker
        assert sorted(nodes["repair"]) == ["a", "b"] and nodes["predict"] == nodes["repair"], (step, nodes)


def test_cluster_run_equals_local(ray_run, local_run):
    result, _ = ray_run
    assert result.summary["executor"] == "ray"
    assert (pd.read_csv(result.run_dir / "rounds.csv")["faults/actor_restarts"] == 0).all()
    assert_identical_runs(result, local_run, "cluster run")


def test_sweep_cells_run_on_both_nodes_and_only_the_driver_writes_mlflow(cluster, project,
                                                                         monkeypatch):
    """Two cells on two one-CPU workers: one per node, at once. Every MLflow run in the store is
    one that the driver process created (the parent and a nested run per cell): the cells only
    record what they would log, and the driver replays it."""
    from mlflow.tracking import MlflowClient

    import pipeline.tracking as tracking
    from pipeline.sweep import run_sweep

    created = []  # MLflow runs created in this (the driver's) process
    init = tracking.MlflowTracker.__init__

    def counted(self, *args, **kwargs):
        init(self, *args, **kwargs)
        created.append(self.run_id)

    monkeypatch.setattr(tracking.MlflowTracker, "__init__", counted)
    assert sorted(cluster.name_of(n["NodeID"]) for n in ray.nodes() if n["Alive"]) == ["a", "b", "head"]
    result = run_sweep("power14", ["r1"], [0, 1], SWEEP)
    assert sorted(cluster.name_of(c["node_id"]) for c in result.cells) == ["a", "b"]
    cells = pd.read_csv(result.sweep_dir / "cells.csv")
    assert sorted(map(cluster.name_of, cells["node_id"])) == ["a", "b"]

    client = MlflowClient(tracking_uri=f"sqlite:///{project / 'mlflow.db'}")
    runs = client.search_runs([e.experiment_id for e in client.search_experiments()])
    assert len(created) == 3 and sorted(r.info.run_id for r in runs) == sorted(created)
    children = [r for r in runs if r.info.run_id != result.parent_run_id]
    assert sorted(r.data.tags["radium.run_id"] for r in children) == sorted(cells["run_id"])
    assert {r.data.tags.get("mlflow.parentRunId") for r in children} == {result.parent_run_id}
    assert sorted(cells["mlflow_run_id"]) == sorted(r.info.run_id for r in children)


class ActorsCannotFit(AssertionError):
    """The chain actors of a lost node cannot be placed on the nodes that are left."""


def _check_actors_fit(startup: dict, node_cpus: float) -> None:
    """All the run's actors, at the CPU share each asks Ray for, on one node of `node_cpus`."""
    actors, share = int(startup["actors"]), startup["actor_num_cpus"]
    if math.floor(node_cpus / share + 1e-9) < actors:
        raise ActorsCannotFit(
            f"{actors} chain actors asking for {share} CPU each do not fit on the remaining "
            f"worker's {node_cpus:g} CPU: the lost node's actors would wait for a CPU forever "
            f"(pipeline.ray_executor.actor_num_cpus)")


def test_a_lost_node_s_actor_restarts_on_the_remaining_node(cluster, ray_run, local_run):
    """ray_run's config again, its two actors on the two workers. Worker b is removed (all its
    processes killed) after round 1 is logged, while round 2's prediction is in flight: Ray
    restarts b's actor on a, the coordinator re-seeds it from the last completed round and runs
    the round that met the lost actor again; the run ends with the undisturbed result and counts
    the restart. First, both actors must fit on the one worker left (checked on ray_run's layout,
    then on this run's own before the removal). Last in the module: one worker is left after it."""
    _check_actors_fit(ray_run[0].summary["timing"]["executor_startup"], node_cpus=1.0)

    def remove_b(step, seen):
        if step == 1:
            assert sorted(seen.nodes[1]["repair"]) == ["a", "b"], seen.nodes[1]
            _check_actors_fit(seen.executor.startup, node_cpus=1.0)
            cluster.cluster.remove_node(cluster.workers["b"])

    result, seen = _run_with_hook(load_config("power14", RAY_RUN), cluster, remove_b)
    rounds = result.summary["config"]["rounds"]
    assert seen.nodes[rounds] == {"repair": ["a", "a"], "predict": ["a", "a"]}
    restarts = pd.read_csv(result.run_dir / "rounds.csv")["faults/actor_restarts"]
    assert restarts.iloc[0] == 0 and restarts.iloc[-1] >= 1
    assert_identical_runs(result, local_run, "cluster run")
