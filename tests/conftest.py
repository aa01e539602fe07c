"""Shared test set-up: fast XLA compiles, JAX's persistent compilation cache in the project
folder, small configs, and the markers that pick the fast tier (`make test-fast`).

The suite is compile-bound (small configs, many kernels), so tests compile with XLA's LLVM
backend optimisations off and XLA:CPU's classic emitters instead of its MLIR fusion emitters:
both compile faster, to the same computations in less optimised code. Benchmarks and
experiments compile with XLA's defaults; RADIUM_TEST_FULL_XLA=1 keeps them for tests too.

Markers, set here by module or by the tasks a test is parametrised with (pytest -m selects):
`ray` (starts a local Ray cluster), `vision` (compiles a camera task's renderer and network),
`slow` (a long end-to-end run). `make test-fast` runs the tests with none of them.
"""

from __future__ import annotations

import os
from pathlib import Path

TEST_XLA_FLAGS = ("--xla_backend_optimization_level=0 --xla_llvm_disable_expensive_passes=true "
                  "--xla_cpu_use_fusion_emitters=false")
if os.environ.get("RADIUM_TEST_FULL_XLA") != "1":  # before JAX is imported; Ray actors inherit it
    os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} {TEST_XLA_FLAGS}".strip()

import pytest  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent

from pipeline.runtime import configure_jax  # noqa: E402

configure_jax(os.environ.get("RADIUM_JAX_CACHE_DIR") or ROOT / ".jax_cache")


# Ray modules that get a worker (and a local Ray) of their own; the other Ray modules share one
# local Ray and, in memory, the kernels of their power14 reference runs. test_placement's highway
# case runs for minutes in processes of its own, so it goes beside the other Ray modules.
SEPARATE_RAY_MODULES: tuple[str, ...] = ("test_placement",)
# modules that share a per-process cached fixture (bundle_helpers.tiny_search_bundle and
# tiny_car_bundle: a tiny run and its export) run on one worker, so each is built once
SHARED_FIXTURE_GROUPS = {"test_bundle_manifest": "search-bundle", "test_robotarium_bundle": "search-bundle",
                         "test_car_bundle": "car-bundle", "test_car_analyze": "car-bundle",
                         "test_car_rosbag": "car-bundle"}


# Modules whose tests start a local Ray of their own (a sweep's or a driver's), not only through
# the ray_cluster fixture, which marks its tests wherever they are.
RAY_MODULES = {"test_ray_executor", "test_faults", "test_sweep", "test_study", "test_multinode"}
# Ray modules that start a multi-node cluster of their own (ray.cluster_utils.Cluster) instead of
# the shared local Ray: in the Ray group, so never beside another Ray cluster, with the shared
# local Ray shut down before them (a process joins one Ray at a time).
OWN_CLUSTER_MODULES = {"test_multinode"}
# Modules about the camera tasks and the renderer: their compiles are the suite's longest.
VISION_MODULES = {"test_car_bundle", "test_car_analyze", "test_car_rosbag", "test_highway_tasks",
                  "test_intersection_tasks", "test_drone_tasks", "test_grasp_tasks",
                  "test_pretrain_check", "test_render"}
# What else is too long for the fast tier (each tens of seconds of compiling or subprocesses on
# 2 cores, in a `make test-fast --durations` run): modules, tests that use these fixtures, and
# single tests as module::name (all its parameters) or module::name[parameter].
SLOW_MODULES = {"test_robotarium_bundle",  # the Robotarium simulator runs a whole bundle
                "test_robotarium_startup",  # the barrier certificate's QP at every start-up step
                "test_predict",  # three power14 runs end to end
                "test_repair_verdicts",  # power14 runs, one stopped and resumed
                "test_diagnostics"}  # power14 fine-tuned and perturbed
SLOW_FIXTURES = {"small_run",  # test_experiment: power14 runs end to end
                 "made"}  # test_bundle_manifest: a search3v5 run and its export
SLOW_TESTS = {
    "test_experiment::test_first_opens_of_a_fresh_sqlite_store_at_once_leave_it_usable",
    "test_power_flow::test_implicit_gradient_matches_backprop_through_newton",
    "test_power_flow::test_nonconverged_flow_is_finite_and_high",
    "test_power_task::test_gradients_match_finite_differences[power57]",
    "test_conv_passes::test_unet_with_the_hand_written_passes_is_xlas_unet",
    "test_views::test_experiment_logs_views",
    "test_search_tasks::test_jit_matches_eager_and_batch_matches_single",
    "test_formation_tasks::test_jit_matches_eager_and_batch_matches_single",
    "test_radium_core::test_jit_run_equals_run_without_jit",
    "test_fiedler::test_jit_equals_eager_and_batch_shapes",
    "test_fiedler::test_gradient_is_v2_outer_product[10]",
    "test_fiedler::test_disconnected_and_repeated_eigenvalues[10]",
    "test_fiedler::test_lowered_program_has_no_custom_call[10]",
    "test_lapack_guard::test_tasks_without_lapack_keep_the_overlap",
    "test_power_task::test_cost_batch_equals_vmap_cost[power57]",
    "test_formation_tasks::test_fiedler_value",
}


def _mark_tiers(item) -> None:
    """Add the ray / vision / slow markers `make test-fast` leaves out (see the docstring)."""
    from envs.registry import VISION_TASKS

    module = item.module.__name__
    params = getattr(getattr(item, "callspec", None), "params", {}).values()
    if module in RAY_MODULES or "ray_cluster" in item.fixturenames:
        item.add_marker(pytest.mark.ray)
    if module in VISION_MODULES or any(isinstance(p, str) and p in VISION_TASKS for p in params):
        item.add_marker(pytest.mark.vision)
    if (module in SLOW_MODULES or SLOW_FIXTURES & set(item.fixturenames)
            or {f"{module}::{item.originalname}", f"{module}::{item.name}"} & SLOW_TESTS):
        item.add_marker(pytest.mark.slow)


def _check_tier_lists(items) -> None:
    """Refuse a name in SLOW_TESTS or the module sets that no test has (renamed or deleted), so a
    stale entry cannot quietly put a long test back into the fast tier; SLOW_TESTS is checked
    in the modules that were collected (a run of one file collects only that one)."""
    modules = {item.module.__name__ for item in items}
    names = {f"{item.module.__name__}::{n}" for item in items for n in (item.originalname, item.name)}
    tests = {tuple(t.split("::", 1)) for t in SLOW_TESTS}
    stale = [f"{m}::{n}" for m, n in sorted(tests) if m in modules and f"{m}::{n}" not in names]
    stale += [m for m in sorted(RAY_MODULES | VISION_MODULES | SLOW_MODULES)
              if not (ROOT / "tests" / f"{m}.py").is_file()]
    if stale:
        raise pytest.UsageError(f"tests/conftest.py names tests that do not exist: {', '.join(stale)}")


def pytest_collection_modifyitems(config, items):
    """`make test` runs two pytest-xdist workers (`--dist loadgroup --no-loadscope-reorder`): the
    suite is compile-bound and one XLA compile keeps one core busy. Each module stays on one worker
    (its module fixtures are built once). The Ray modules are the longest part: they form one group
    (SEPARATE_RAY_MODULES may split some off, each with its own local Ray; the fault tests look
    only at their own cluster's processes), scheduled first; the other modules follow in file
    order, to whichever worker is free."""
    ray_modules = {item.module.__name__ for item in items if "ray_cluster" in item.fixturenames}

    def group(module: str) -> str:
        if module in SEPARATE_RAY_MODULES and module in ray_modules:
            return f"ray-{module}"
        if module in ray_modules or module in OWN_CLUSTER_MODULES:
            return "ray"
        return SHARED_FIXTURE_GROUPS.get(module, module)

    _check_tier_lists(items)
    for item in items:
        _mark_tiers(item)
        _GROUP_OF[item.nodeid] = group(item.module.__name__)
        item.add_marker(pytest.mark.xdist_group(_GROUP_OF[item.nodeid]))

    def rank(item) -> int:
        g = group(item.module.__name__)
        return 0 if g.startswith("ray-") else 1 if g == "ray" else 2

    items.sort(key=rank)  # stable: file order within each rank


@pytest.fixture
def isolated_project(tmp_path, monkeypatch):
    """A throw-away project folder: runs/ and mlflow.db land in tmp_path."""
    monkeypatch.setenv("RADIUM_PROJECT_DIR", str(tmp_path))
    return tmp_path


_GROUP_OF: dict[str, str] = {}  # test node id -> its xdist group (set at collection)
_ray_started_here = False  # True while a Ray that ray_cluster started is up


@pytest.fixture
def ray_cluster():
    """One local Ray per group of Ray tests (start + stop cost seconds): 2 CPUs, no dashboard, a
    fixed object store. Started on first use and shut down when the worker leaves the group
    (pytest_runtest_teardown below): an idle local Ray keeps using CPU for the rest of the
    session otherwise. Executors leave a Ray they did not start alone."""
    global _ray_started_here
    ray = pytest.importorskip("ray")
    if not ray.is_initialized():
        from pipeline.ray_executor import start_local_ray

        start_local_ray(2)
        _ray_started_here = True
    return ray


@pytest.hookimpl(trylast=True)
def pytest_runtest_teardown(item, nextitem):
    global _ray_started_here
    leaving = nextitem is None or _GROUP_OF.get(nextitem.nodeid) != _GROUP_OF.get(item.nodeid)
    # a module with a cluster of its own comes next: it cannot join it while this one is up
    leaving = leaving or (nextitem.module.__name__ in OWN_CLUSTER_MODULES
                          and nextitem.module is not item.module)
    if _ray_started_here and leaving:
        import ray

        ray.shutdown()
        _ray_started_here = False
