"""executor=ray: the same chains as executor=local for the same seed, whatever the actor layout.

Each chain's keys come from its global index and its arithmetic is the same in every layout, but
XLA may vectorise the batched power-flow kernel differently for another number of chains per
call (a block of 1 or 2 against LocalExecutor's 2 or 4), which can change float32 rounding in the
last bits; results are therefore compared to rtol=1e-5 (about 100 float32 ulps), atol=1e-6.
MH acceptance rates get atol=1e-4: they are exp of a difference of two log-densities of size
~1e3, whose float32 rounding (~6e-5 each) passes straight into the rate.
"""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from pipeline.config import ConfigError, load_config
from pipeline.coordinator import run_experiment

ray = pytest.importorskip("ray")

from pipeline.ray_executor import actor_num_cpus, chain_blocks  # noqa: E402

SMALL = ["executor=local", "rounds=3", "steps_per_round=3", "quench_rounds=1", "evaluation.test_set_size=64",
         "tracking.enabled=false", "output.progress=false"]
# Fixed steps: a chain's path then depends on its accept decisions and proposals only, and the
# executors agree to float32 round-off. Adapted steps feed each step's acceptance probability,
# whose round-off differs between batch shapes, back into the step (test_adapted_steps_...).
FIXED_STEPS = ["repair.step_size=1e-6", "predict.step_size=1e-2"]
RTOL, ATOL = 1e-5, 1e-6
ACCEPTANCE_ATOL = 1e-4
# exp of a float32 difference of log-densities in the hundreds: round-off of about 1e-3 relative
METROPOLIS_ATOL = 1e-3


@pytest.fixture(scope="module")
def project(tmp_path_factory):
    mp = pytest.MonkeyPatch()
    root = tmp_path_factory.mktemp("project")
    mp.setenv("RADIUM_PROJECT_DIR", str(root))
    yield root
    mp.undo()


@pytest.fixture(scope="module")
def local_runs(project):
    """executor=local reference runs, by chain count (4 chains and 3 steps per round: the kernels of
    test_experiment and test_faults, from the compilation cache if they ran first)."""
    return {n: run_experiment(load_config("power14", SMALL + FIXED_STEPS + [f"chains={n}"])) for n in (2, 4)}


def _numbers(tree, prefix=""):
    """Flatten a summary part into {dotted key: number} (lists are indexed; text such as the
    failure set's `meaning` is left out)."""
    if isinstance(tree, dict):
        return {k: v for key, sub in tree.items() for k, v in _numbers(sub, f"{prefix}{key}.").items()}
    if isinstance(tree, (list, tuple)):
        return {k: v for i, sub in enumerate(tree) for k, v in _numbers(sub, f"{prefix}{i}.").items()}
    if tree is None or isinstance(tree, str):
        return {}
    return {prefix.rstrip("."): tree}


def assert_same_run(got, want, rtol=RTOL):
    np.testing.assert_allclose(got.final_theta, want.final_theta, rtol=rtol, atol=ATOL)
    np.testing.assert_allclose(got.final_phis, want.final_phis, rtol=rtol, atol=ATOL)
    assert got.summary["final_policy_chain"] == want.summary["final_policy_chain"]
    for part in ("initial", "repaired", "failure_set", "step_sizes"):
        g, w = _numbers(got.summary[part]), _numbers(want.summary[part])
        assert g.keys() == w.keys()
        for key in w:
            np.testing.assert_allclose(g[key], w[key], rtol=rtol, atol=ATOL, err_msg=f"{part}.{key}")
    g, w = (pd.read_csv(r.run_dir / "rounds.csv") for r in (got, want))
    assert list(g.columns) == list(w.columns) and len(g) == len(w) == got.summary["config"]["rounds"]
    for column in w.columns:
        if not column.startswith(("time/", "faults/")):
            atol = (ACCEPTANCE_ATOL if column.endswith("acceptance_rate") else
                    METROPOLIS_ATOL if column.endswith("metropolis_probability") else ATOL)
            np.testing.assert_allclose(g[column].to_numpy(float), w[column].to_numpy(float),
                                       rtol=rtol, atol=atol, err_msg=column)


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
    assert startup["actors"] == 2 * blocks and startup["actor_num_cpus"] == 2 / (2 * blocks)
    assert startup["ready_seconds"] > 0 and startup["max_first_call_seconds"] > 0
    rounds = pd.read_csv(result.run_dir / "rounds.csv")
    for population in ("repair", "predict"):  # per-round timings, logged as metrics too
        assert (rounds[f"time/{population}_compute_seconds"] > 0).all()
        assert (rounds[f"time/{population}_overhead_seconds"] >= 0).all()
    assert_same_run(result, local_runs[chains])
    assert ray.is_initialized()  # the session's cluster is not the executor's to shut down


def test_adapted_steps_agree_across_executors_to_their_round_off(ray_cluster, project):
    """step_size auto, one chain per actor against both chains in one local batch: the adapted
    steps, positions and figures agree to 1e-3 relative (the acceptance probabilities' round-off
    fed through dual averaging), and the chains take the same decisions."""
    adapted = SMALL + ["chains=2"]
    want = run_experiment(load_config("power14", adapted))
    got = run_experiment(load_config("power14", adapted + ["executor=ray", "ray.chains_per_actor=1"]))
    assert got.summary["step_sizes"]["repair"]["mode"] == "auto"
    assert_same_run(got, want, rtol=1e-3)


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
    assert actor_num_cpus(3, 2.0) == 0.6666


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
