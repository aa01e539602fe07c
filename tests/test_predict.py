"""Method predict: failure prediction alone, against theta0 or a chosen policy, with no repair."""

import json

import numpy as np
import pytest

from hardware_export import read_policy
from pipeline.cli import main
from pipeline.config import ConfigError, load_config
from pipeline.coordinator import run_experiment

SMALL = ["executor=local", "rounds=3", "steps_per_round=3", "chains=4", "quench_rounds=1",
         "evaluation.test_set_size=64", "output.progress=false", "tracking.enabled=false",
         "output.export_bundle=false"]


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """An r1 run, then predict against theta0 and against the r1 run's repaired policy."""
    root = tmp_path_factory.mktemp("project")
    mp = pytest.MonkeyPatch()
    mp.setenv("RADIUM_PROJECT_DIR", str(root))
    try:
        repaired = run_experiment(load_config("power14", SMALL))
        nominal = run_experiment(load_config("power14", [*SMALL, "method=predict"]))
        chosen = run_experiment(load_config("power14", [*SMALL, "method=predict",
                                                        f"policy.from_run={repaired.run_id}"]))
        yield root, repaired, nominal, chosen
    finally:
        mp.undo()


def test_predict_attacks_theta0_and_runs_no_repair(runs):
    root, repaired, nominal, _ = runs
    summary = nominal.summary
    assert summary["repair_verdict"]["verdict"] == "not_run"
    assert summary["initial"] == summary["repaired"]
    assert set(summary["step_sizes"]) == {"predict"}
    theta, _ = read_policy(nominal.run_dir / "policy.parquet")
    # the same seed draws the same theta0 as the r1 run started from: its initial test figures
    assert repaired.summary["initial"] == summary["initial"]
    np.testing.assert_array_equal(theta, nominal.final_theta)
    assert summary["failure_set"]["size"] == 4 and "meaning" in summary["failure_set"]
    # the failure chains moved: they are not the prior draws they started from
    assert summary["failure_set"]["mean_pairwise_distance"] > 0


def test_predict_against_a_chosen_run_uses_its_repaired_policy(runs):
    _, repaired, _, chosen = runs
    np.testing.assert_array_equal(chosen.final_theta, repaired.final_theta)
    # that policy on the same test set: the r1 run's repaired figures are this run's initial ones
    assert chosen.summary["initial"]["failure_rate"] == repaired.summary["repaired"]["failure_rate"]
    np.testing.assert_allclose(chosen.summary["initial"]["mean_cost"],
                               repaired.summary["repaired"]["mean_cost"], rtol=1e-6)


def test_a_missing_or_foreign_policy_is_a_config_error(runs, capsys):
    root, _, nominal, _ = runs
    with pytest.raises(ConfigError, match="policy.from_run: .*no run 'nope'"):
        run_experiment(load_config("power14", [*SMALL, "method=predict", "policy.from_run=nope"]))
    with pytest.raises(ConfigError, match="set one"):
        load_config("power14", ["policy.from_run=a", "policy.from_bundle=b"])
    code = main(["experiment", "power14", "--method", "predict", *SMALL,
                 f"policy.from_bundle={root / 'no-such-bundle'}"])
    assert code == 2 and "error: policy.from_bundle" in capsys.readouterr().err
