"""benchmarks/repair_verdicts.py: one row per finished run, and a run stopped mid-way resumes
from its checkpoint instead of starting over (its row equals that of a run never stopped)."""

from __future__ import annotations

import csv
import importlib.util
from pathlib import Path

import pytest

from pipeline.checkpoint import RunRecord

ROOT = Path(__file__).resolve().parent.parent
TINY = "rounds=2 steps_per_round=2 chains=2 quench_rounds=1 evaluation.test_set_size=16"


def _script():
    spec = importlib.util.spec_from_file_location("repair_verdicts", ROOT / "benchmarks" / "repair_verdicts.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _rows(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_an_interrupted_run_resumes_and_its_row_equals_an_uninterrupted_one(isolated_project):
    script = _script()
    runs, out = isolated_project / "verdicts", isolated_project / "verdicts.csv"
    argv = ["--tasks", "power14", "--seeds", "0", "--args", TINY, "--runs-dir", str(runs), "--out", str(out)]
    assert script.main(argv) == 0
    (first,) = _rows(out)
    run_dir = Path(first["run_dir"])
    # a run killed in its last round: the checkpoint of the round before, no summary, no row
    (run_dir / "summary.json").unlink()
    out.unlink()
    plan = RunRecord.load(run_dir).checkpoint.config
    assert script.unfinished_run(runs / "power14", plan) == run_dir.name
    assert script.main(argv) == 0
    (again,) = _rows(out)
    assert again["run_dir"] == first["run_dir"]  # resumed, not a new run folder
    assert len(list((runs / "power14").iterdir())) == 1
    for field in ("initial_failure_rate", "repaired_failure_rate", "repaired_mean_cost", "verdict",
                  "repair_step_size", "predict_step_size"):
        assert again[field] == first[field], field
    # a finished run is not resumed: the row is there, so nothing runs
    assert script.main(argv) == 0 and len(_rows(out)) == 1
    assert script.unfinished_run(runs / "power14", plan) is None


def test_the_report_puts_the_paper_profile_beside_the_default_and_leaves_out_overridden_rows():
    script = _script()

    def row(profile, seed, repaired, verdict, overrides=""):
        return {"task": "power14", "profile": profile, "method": "r1", "seed": str(seed), "overrides": overrides,
                "initial_failure_rate": "1.0", "initial_ci_low": "0.996", "initial_ci_high": "1.0",
                "repaired_failure_rate": str(repaired), "repaired_ci_low": str(repaired / 2),
                "repaired_ci_high": str(repaired * 2), "verdict": verdict, "wall_seconds": "53.3",
                "repair_step_size": "0.000544", "predict_step_size": "0.48"}

    table = script.report([row("default", 0, 0.012, "better"), row("paper", 0, 0.029, "better"),
                           {**row("default", 1, 0.01, "better"), "repaired_distance": "0.042"}, row("default", 0, 0.5, "unclear", "chains=2")])
    lines = table.splitlines()
    assert len(lines) == 4  # header, rule, seeds 0 and 1; the overridden row is not in the table
    assert lines[2] == ("| power14 | 0 | 100.0 % [99.6, 100.0] | 1.2 % [0.6, 2.4] | better | 53 | 0.00054 | 0.48 "
                        "| - | 2.9 % [1.5, 5.8] | better |")
    assert lines[3].endswith("| 0.48 | 4.2 % | - | - |")


def test_into_replaces_only_the_table_between_the_markers(tmp_path):
    script = _script()
    page = tmp_path / "page.md"
    page.write_text(f"before\n{script.BEGIN}\nold table\n{script.END}\nafter\n")
    script.put_table(page, "| new |")
    assert page.read_text() == f"before\n{script.BEGIN}\n| new |\n{script.END}\nafter\n"
    page.write_text("no markers\n")
    with pytest.raises(SystemExit, match="verdicts:begin"):
        script.put_table(page, "| new |")
    assert page.read_text() == "no markers\n"
