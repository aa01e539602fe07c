"""The repair diagnostics in benchmarks/: cost_roughness (how smooth J is at a step's scale) and
repair_reach (how far a direct fine-tune of θ0 gets), on power14, whose cost is smooth."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def _script(name: str):
    spec = importlib.util.spec_from_file_location(name, ROOT / "benchmarks" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_a_smooth_cost_changes_in_proportion_to_the_move(tmp_path):
    out = tmp_path / "roughness.json"
    assert _script("cost_roughness").main(["--tasks", "power14", "--out", str(out)]) == 0
    (result,) = json.loads(out.read_text())["results"]
    sizes = {row["relative_size"]: row for row in result["sizes"]}
    assert sizes[1e-2]["over_linear"] == 1.0
    for d in (1e-3, 1e-4):  # linear within a factor of 2 where float32 resolves the move
        assert 0.5 < sizes[d]["over_linear"] < 2.0, sizes[d]
    assert sizes[1e-4]["median_abs_change"] < sizes[1e-2]["median_abs_change"] / 20


def test_the_fine_tune_records_its_path_and_lowers_the_training_cost(tmp_path):
    out = tmp_path / "reach.json"
    argv = ["--tasks", "power14", "--seed", "0", "--train", "32", "--batch", "8", "--steps", "6",
            "--eval-every", "3", "--learning-rate", "1e-2", "--out", str(out)]
    assert _script("repair_reach").main(argv) == 0
    (result,) = json.loads(out.read_text())["results"]
    steps = [row["step"] for row in result["history"]]
    assert steps == [0, 3, 6]
    first, last = result["history"][0], result["history"][-1]
    assert first["relative_distance"] == 0.0 < last["relative_distance"]
    assert last["test_mean_cost"] < first["test_mean_cost"]  # power14's θ0 fails everywhere
    for row in result["history"]:
        low, high = row["test_ci"]
        assert 0.0 <= low <= row["test_failure_rate"] <= high <= 1.0
