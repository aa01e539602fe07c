"""Where a benchmark writes its results file: bench-results/ (untracked) by default, so a run
never overwrites the committed baselines; benchmarks/results/ with RADIUM_BENCH_UPDATE=1, which
`make bench UPDATE=1` sets.
"""

from __future__ import annotations

import os
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
BASELINES = ROOT / "benchmarks" / "results"  # committed, what the docs cite
SCRATCH = ROOT / "bench-results"  # gitignored


def updating_baselines() -> bool:
    """True when RADIUM_BENCH_UPDATE=1; anything but unset, empty, 0 or 1 is refused."""
    flag = os.environ.get("RADIUM_BENCH_UPDATE", "")
    if flag not in ("", "0", "1"):
        raise SystemExit(f"error: RADIUM_BENCH_UPDATE must be 0 or 1 (1: write the committed "
                         f"baselines in benchmarks/results/), got {flag!r}")
    return flag == "1"


def results_path(name: str) -> Path:
    """The path of results file `name` in this run's results folder (created)."""
    folder = BASELINES if updating_baselines() else SCRATCH
    folder.mkdir(parents=True, exist_ok=True)
    return folder / name
