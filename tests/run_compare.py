"""Two runs compared bit for bit (what the placement, executor and fault tests require), and the
project folder those modules' runs share."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest


def summary_figures(tree, prefix=""):
    """A summary part as {dotted key: value}, every leaf (numbers exactly, text as it is)."""
    if isinstance(tree, dict):
        return {k: v for key, sub in tree.items() for k, v in summary_figures(sub, f"{prefix}{key}.").items()}
    if isinstance(tree, (list, tuple)):
        return {k: v for i, sub in enumerate(tree) for k, v in summary_figures(sub, f"{prefix}{i}.").items()}
    return {prefix.rstrip("."): tree}


def assert_identical_runs(got, want, label: str = "") -> None:
    """Same final policy and failures, summary figures and non-time rounds.csv columns."""
    assert np.array_equal(got.final_theta, want.final_theta), f"{label}: final policy"
    assert np.array_equal(got.final_phis, want.final_phis), f"{label}: final failures"
    assert got.summary["final_policy_chain"] == want.summary["final_policy_chain"], label
    for part in ("initial", "repaired", "failure_set", "step_sizes"):
        assert summary_figures(got.summary[part]) == summary_figures(want.summary[part]), f"{label}: {part}"
    g, w = (pd.read_csv(r.run_dir / "rounds.csv") for r in (got, want))
    assert list(g.columns) == list(w.columns) and len(g) == len(w) == got.summary["config"]["rounds"]
    columns = [c for c in w.columns if not c.startswith(("time/", "faults/"))]
    pd.testing.assert_frame_equal(g[columns], w[columns], check_exact=True, obj=f"{label}: rounds.csv")


def result_from_run_dir(run_dir: Path):
    """The RunResult of a finished run from its folder (a run made in another process)."""
    from hardware_export.parquet import read_failure_set, read_policy
    from pipeline.coordinator import RunResult

    summary = json.loads((run_dir / "summary.json").read_text())
    theta, _ = read_policy(run_dir / "policy.parquet")
    failures, _ = read_failure_set(run_dir / "failures.parquet")
    return RunResult(summary["run_id"], run_dir, summary, theta, failures["phi"])


def module_project(name: str):
    """A module-scoped fixture: $RADIUM_PROJECT_DIR set to a fresh folder `name` for the module's runs."""

    @pytest.fixture(scope="module")
    def project(tmp_path_factory):
        mp = pytest.MonkeyPatch()
        root = tmp_path_factory.mktemp(name)
        mp.setenv("RADIUM_PROJECT_DIR", str(root))
        yield root
        mp.undo()

    return project
