"""Tiny runs and their bundles (search3v5, highway_car), made once per test process and shared
by the bundle tests.

The search bundle is written through the CLI (`python -m pipeline export`), so that path is
exercised too, with a prior sample of TINY_SEARCH_PRIOR scenarios instead of the target's 20 so
that the start-up test stays short. Test modules copy a bundle before corrupting it.
"""

from __future__ import annotations

import atexit
import contextlib
import functools
import io
import os
import shutil
import tempfile
from pathlib import Path

TINY_SEARCH = ["executor=local", "rounds=2", "steps_per_round=2", "chains=4", "quench_rounds=1",
               "evaluation.test_set_size=32", "tracking.enabled=false", "output.progress=false"]
TINY_SEARCH_PRIOR = 2  # prior scenarios in the tiny search bundle (RobotariumTarget.prior_sample_size)


@contextlib.contextmanager
def robotarium_prior_sample(size: int):
    """RobotariumTarget.prior_sample_size set to `size` inside the block (a bundle written or
    rewritten there gets that many prior scenarios; load_bundle only needs it to be > 0)."""
    from hardware_export.robotarium import RobotariumTarget

    previous = RobotariumTarget.prior_sample_size
    RobotariumTarget.prior_sample_size = size
    try:
        yield
    finally:
        RobotariumTarget.prior_sample_size = previous


@functools.lru_cache(maxsize=None)
def tiny_search_bundle() -> tuple[Path, Path, str]:
    """(run_dir, bundle_dir, printed CLI output) of a 2-round search3v5 run, exported."""
    from pipeline.cli import main
    from pipeline.config import load_config
    from pipeline.coordinator import run_experiment

    root = Path(tempfile.mkdtemp(prefix="radium-bundle-tests-"))
    atexit.register(shutil.rmtree, root, True)
    previous = os.environ.get("RADIUM_PROJECT_DIR")
    os.environ["RADIUM_PROJECT_DIR"] = str(root)
    try:
        result = run_experiment(load_config("search3v5", TINY_SEARCH),
                                console=_quiet_console())
        out = io.StringIO()
        with contextlib.redirect_stdout(out), robotarium_prior_sample(TINY_SEARCH_PRIOR):
            code = main(["export", result.run_id])
        assert code == 0, out.getvalue()
    finally:
        if previous is None:
            os.environ.pop("RADIUM_PROJECT_DIR", None)
        else:
            os.environ["RADIUM_PROJECT_DIR"] = previous
    bundle = root / "bundles" / "search3v5" / result.run_id
    return result.run_dir, bundle, out.getvalue()


TINY_CAR = ["executor=local", "method=r0", "rounds=1", "steps_per_round=1", "chains=2",
            "quench_rounds=0", "evaluation.test_set_size=4", "tracking.enabled=false",
            "output.progress=false", "output.views=false"]  # views: tests/test_views.py


@functools.lru_cache(maxsize=None)
def tiny_car_bundle() -> tuple[Path, Path]:
    """(run_dir, bundle_dir) of a one-round highway_car run (method r0: no gradient compile)."""
    from hardware_export import write_bundle
    from pipeline.config import load_config
    from pipeline.coordinator import run_experiment

    root = Path(tempfile.mkdtemp(prefix="radium-car-bundle-tests-"))
    atexit.register(shutil.rmtree, root, True)
    previous = os.environ.get("RADIUM_PROJECT_DIR")
    os.environ["RADIUM_PROJECT_DIR"] = str(root)
    try:
        result = run_experiment(load_config("highway_car", TINY_CAR), console=_quiet_console())
    finally:
        if previous is None:
            os.environ.pop("RADIUM_PROJECT_DIR", None)
        else:
            os.environ["RADIUM_PROJECT_DIR"] = previous
    return result.run_dir, write_bundle(result.run_dir, root / "bundles")


def _quiet_console():
    from rich.console import Console

    return Console(file=io.StringIO())
