"""One tiny search3v5 run and its bundle, made once per test session and shared by the bundle tests.

The bundle is written through the CLI (`python -m pipeline export`), so that path is exercised
too. Test modules copy it before corrupting it.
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
        with contextlib.redirect_stdout(out):
            code = main(["export", result.run_id])
        assert code == 0, out.getvalue()
    finally:
        if previous is None:
            os.environ.pop("RADIUM_PROJECT_DIR", None)
        else:
            os.environ["RADIUM_PROJECT_DIR"] = previous
    bundle = root / "bundles" / "search3v5" / result.run_id
    return result.run_dir, bundle, out.getvalue()


def _quiet_console():
    from rich.console import Console

    return Console(file=io.StringIO())
