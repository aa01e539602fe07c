"""Command-line options outside a run's config: pretrain's, render's and study-report's."""

import pytest

from pipeline.cli import main


@pytest.mark.parametrize("command", ["pretrain", "render"])
@pytest.mark.parametrize("seed", ["-1", "4294967296", "1.5"])
def test_pretrain_and_render_refuse_the_seeds_experiments_refuse(command, seed, capsys):
    """--seed of pretrain and render follows the experiments' rule: PRNGKey keeps 32 bits, so
    2**32 would silently be seed 0 (and the render's default output is a committed docs image)."""
    with pytest.raises(SystemExit) as stop:
        main([command, "highway", "--seed", seed])
    assert stop.value.code == 2
    assert "seed must be an integer in [0, 2**32 - 1]" in capsys.readouterr().err


def test_study_report_refuses_a_negative_runtime_trial_count(capsys):
    assert main(["study-report", "any-study", "--runtime-trials", "-1"]) == 2
    assert "--runtime-trials must be >= 0" in capsys.readouterr().err


def test_a_bad_conv_passes_setting_is_an_error_before_any_work(monkeypatch, tmp_path, capsys):
    monkeypatch.setenv("RADIUM_PROJECT_DIR", str(tmp_path))
    monkeypatch.setenv("RADIUM_CONV_PASSES", "gpu")
    assert main(["experiment", "power14", "--executor", "local"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: $RADIUM_CONV_PASSES='gpu': allowed xla_cpu, xla")
    assert not (tmp_path / "runs").exists()  # nothing written
