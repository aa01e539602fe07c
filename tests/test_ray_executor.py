"""executor=ray: the same chains as executor=local for the same seed, whatever the actor layout.

Each chain's keys come from its global index, and every executor advances a chain with the same
one-chain kernel call (pipeline.per_chain), so the runs agree bit for bit: positions, summaries
and every non-time rounds.csv column, with fixed or adapted step sizes.
"""

from __future__ import annotations

import json

import pandas as pd
import pytest

from pipeline.config import ConfigError, load_config
from pipeline.coordinator import run_experiment
from run_compare import assert_identical_runs, module_project

ray = pytest.importorskip("ray")

from pipeline.ray_executor import actor_num_cpus, chain_blocks  # noqa: E402

SMALL = ["executor=local", "rounds=3", "steps_per_round=3", "quench_rounds=1", "evaluation.test_set_size=64",
         "tracking.enabled=false", "output.progress=false"]
# fixed steps (the adapted ones are test_adapted_steps_...)
FIXED_STEPS = ["repair.step_size=1e-6", "predict.step_size=1e-2"]


project = module_project("project")


@pytest.fixture(scope="module")
def local_runs(project):
    """executor=local reference runs, by chain count (4 chains and 3 steps per round: the kernels of
    test_experiment and test_faults, from the compilation cache if they ran first)."""
    return {n: run_experiment(load_config("power14", SMALL + FIXED_STEPS + [f"chains={n}"])) for n in (2, 4)}


@pytest.mark.parametrize("chains,chains_per_actor,blocks", [
    # one actor per population: the kernel of test_faults' runs and of the sweep's cells (an
    # in-process executor with the actors' XLA flags), compiled once for the suite
    (4, 4, 1),
    (2, 1, 2),  # the design card's one chain per actor: blocks gathered by their bounds
    # the default layout end to end: on the 2-CPU test cluster it is one chain per actor too, so
    # it costs a run but no compile (the kernel is the case above's)
    (2, "auto", 2),
])
def test_ray_matches_local(ray_cluster, local_runs, chains, chains_per_actor, blocks):
    config = load_config("power14", SMALL + FIXED_STEPS + [f"chains={chains}", "executor=ray",
                                                           f"ray.chains_per_actor={chains_per_actor}"])
    result = run_experiment(config)
    assert result.summary["executor"] == "ray"
    assert json.loads((result.run_dir / "summary.json").read_text())["config"]["ray"] == {
        "address": None, "chains_per_actor": chains_per_actor, "max_restarts": 3, "pin_cpus": False}
    startup = result.summary["timing"]["executor_startup"]
    # one actor per block holds both populations' chains; at most 2 blocks: a CPU each
    assert startup["actors"] == blocks and startup["actor_num_cpus"] == 1.0
    assert startup["ready_seconds"] > 0 and startup["max_compile_seconds"] > 0
    rounds = pd.read_csv(result.run_dir / "rounds.csv")
    for population in ("repair", "predict"):  # per-round timings, logged as metrics too
        assert (rounds[f"time/{population}_compute_seconds"] > 0).all()
        assert (rounds[f"time/{population}_overhead_seconds"] >= 0).all()
    assert_identical_runs(result, local_runs[chains], f"ray {chains_per_actor}")
    assert ray.is_initialized()  # the session's cluster is not the executor's to shut down


def test_adapted_steps_are_identical_across_executors(ray_cluster, project):
    """step_size auto, one chain per actor against local: the adapted steps, positions and figures
    are the same bits."""
    adapted = SMALL + ["chains=2"]
    want = run_experiment(load_config("power14", adapted))
    got = run_experiment(load_config("power14", adapted + ["executor=ray", "ray.chains_per_actor=1"]))
    assert got.summary["step_sizes"]["repair"]["mode"] == "auto"
    assert_identical_runs(got, want, "adapted steps")


def test_chain_blocks_rule():
    assert chain_blocks(4, 1, 2) == [(0, 1), (1, 2), (2, 3), (3, 4)]
    assert chain_blocks(5, 2, 2) == [(0, 2), (2, 4), (4, 5)]
    assert chain_blocks(5, "auto", 2) == [(0, 3), (3, 5)]  # uneven: the executor gathers blocks by their bounds
    assert chain_blocks(10, "auto", 2) == [(0, 5), (5, 10)]  # 2 cores: 2 actors per population
    assert chain_blocks(10, "auto", 4) == [(0, 3), (3, 6), (6, 8), (8, 10)]
    assert chain_blocks(10, "auto", 16) == [(i, i + 1) for i in range(10)]  # a CPU per chain
    assert chain_blocks(3, "auto", 16) == [(0, 1), (1, 2), (2, 3)]  # never more actors than chains
    assert chain_blocks(3, "auto", 1) == [(0, 3)]
    with pytest.raises(ValueError, match="positive integer or 'auto'"):
        chain_blocks(4, 0, 2)
    assert actor_num_cpus(2, 2.0) == 1.0 and actor_num_cpus(8, 2.0) == 0.25
    assert actor_num_cpus(3, 2.0) == 0.5  # whole actors per CPU
    # several nodes: the actors still fit when the largest node is lost
    assert actor_num_cpus(2, 2.0, largest_node_cpus=1.0) == 0.5
    assert actor_num_cpus(8, 12.0, largest_node_cpus=4.0) == 1.0
    assert actor_num_cpus(10, 12.0, largest_node_cpus=4.0) == 0.5


def test_ray_executor_needs_a_registered_task():
    from pipeline.ray_executor import RayExecutor

    with pytest.raises(ValueError, match="registered task"):
        RayExecutor(object(), None, {}, 0)


@pytest.mark.parametrize("value,expected", [("auto", "auto"), ("1", 1), ("16", 16)])
def test_config_chains_per_actor(value, expected):
    config = load_config("power14", ["executor=ray", f"ray.chains_per_actor={value}"])
    assert config.executor == "ray" and config.ray.chains_per_actor == expected
    assert load_config("power14").ray.chains_per_actor == "auto"
    assert load_config("power14").executor == "ray"  # the default of make experiment


@pytest.mark.parametrize("override,fragment", [
    ("ray.chains_per_actor=0", "ray.chains_per_actor must be a positive integer or 'auto', got 0"),
    ("ray.chains_per_actor=-2", "ray.chains_per_actor must be a positive integer or 'auto'"),
    ("ray.chains_per_actor=2.5", "ray.chains_per_actor must be a positive integer or 'auto'"),
    ("ray.chains_per_actor=true", "ray.chains_per_actor must be a positive integer or 'auto'"),
    ("ray.chains_per_actor=many", "ray.chains_per_actor must be a positive integer or 'auto'"),
    ("ray.address=3", "ray.address must be a string"),
    ("ray.workers=2", "unknown config key ray.workers"),
    ("executor=dask", "executor must be one of local, ray"),
])
def test_config_rejects_bad_ray_values(override, fragment):
    with pytest.raises(ConfigError, match=fragment.replace("(", r"\(").replace(")", r"\)")):
        load_config("power14", [override])
