"""docs/own-task.md's worked example runs: docs/examples/my_task.py, loaded the way a user loads
a task of their own (through $RADIUM_TASK_MODULES), through a tiny experiment from the CLI."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np

from hardware_export import read_policy

ROOT = Path(__file__).resolve().parent.parent
EXAMPLE = ROOT / "docs" / "examples" / "my_task.py"
EXAMPLE_CONF = ROOT / "docs" / "examples" / "my_task.yaml"
PAGE = ROOT / "docs" / "own-task.md"
TINY = ["rounds=3", "steps_per_round=3", "chains=4", "quench_rounds=1",
        "evaluation.test_set_size=64"]


def test_the_example_task_runs_through_radium_task_modules(isolated_project, monkeypatch):
    from envs.registry import make_task, task_names
    from pipeline.cli import main

    monkeypatch.setenv("RADIUM_TASK_MODULES", str(EXAMPLE))
    assert "point_mass" in task_names()
    task = make_task("point_mass")
    assert (task.theta_dim, task.phi_dim) == (2, 2)
    assert main(["experiment", "point_mass", "--config", str(EXAMPLE_CONF), "--executor", "local",
                 "--no-tracking", "--no-progress", *TINY]) == 0
    (run_dir,) = (isolated_project / "runs" / "point_mass").iterdir()
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["config"]["rounds"] == 3 and summary["config"]["repair"]["potential_scale"] == 10.0
    for part in ("initial", "repaired"):
        assert 0.0 <= summary[part]["failure_rate"] <= 1.0
    theta, meta = read_policy(run_dir / "policy.parquet")
    assert theta.shape == (2,) and np.all(np.isfinite(theta)) and meta["radium.task"] == "point_mass"
    assert (isolated_project / "bundles" / "point_mass" / run_dir.name / "manifest.json").exists()


def test_the_page_shows_the_example_as_it_is():
    """Every ```python block of docs/own-task.md that is not a shell session is the example's code."""
    source = EXAMPLE.read_text()
    blocks = re.findall(r"```python\n(.*?)```", PAGE.read_text(), flags=re.S)
    assert blocks, "docs/own-task.md shows no code of docs/examples/my_task.py"
    for block in blocks:
        assert block.strip() in source, f"docs/own-task.md shows code that my_task.py lacks:\n{block}"
    assert "docs/examples/my_task.py" in PAGE.read_text()
