"""`make pretrain CHECK=1` on a retrain that is not bit for bit the shipped file: the two policies
are scored on the same test scenes and McNemar's exact test says whether they fail alike.

Why: another CPU rounds differently, so a retrain there never equals the shipped floats; the
check must then tell a policy of the same competence from a different one (quick highway_car)."""

from __future__ import annotations

import numpy as np
import pytest

from envs import weights
from pipeline.pretrain import mcnemar_exact_p


def test_mcnemar_exact_p_known_values():
    assert mcnemar_exact_p(0, 0) == 1.0                       # no discordant scene
    assert mcnemar_exact_p(3, 3) == 1.0                       # capped at 1
    assert mcnemar_exact_p(0, 6) == pytest.approx(2 / 64)     # 2 x (1/2)^6
    assert mcnemar_exact_p(9, 1) == pytest.approx(2 * 11 / 1024)
    assert mcnemar_exact_p(1, 9) == mcnemar_exact_p(9, 1)     # two-sided


def test_check_scores_a_retrain_that_differs_in_its_floats(tmp_path, monkeypatch, capsys):
    from pipeline.cli import main

    competent, competent_info = weights.load_theta0("highway_car", 8_366)  # the shipped theta0
    monkeypatch.setattr(weights, "WEIGHTS_DIR", tmp_path)
    shipped = weights.weights_path("highway_car")
    args = ["pretrain", "highway_car", "--quick", "--no-tracking"]
    assert main(args + ["--out", str(shipped)]) == 0
    theta, info = weights.load_theta0("highway_car", 8_366)
    check = args + ["--check", "--check-samples", "20"]

    moved = theta.copy()
    moved[100] = np.nextafter(moved[100], np.float32(np.inf))  # one ulp: the same policy
    weights.save_theta0(shipped, moved, info)
    assert main(check) == 0
    out = capsys.readouterr().out
    assert "not bit for bit" in out and "(1 of 8366 entries differ)" in out
    assert "on the same 20 test scenes" in out and "reproduced within sampling error" in out

    # the competent shipped policy against the quick retrain's (most of the 20 scenes apart)
    weights.save_theta0(shipped, competent, competent_info)
    assert main(check) == 1
    out = capsys.readouterr().out
    assert "NOT reproduced: the two policies fail at different rates" in out

    with pytest.raises(SystemExit) as refused:
        main(args + ["--check", "--check-samples", "0"])
    assert refused.value.code == 2 and "--check-samples: must be a positive integer" in capsys.readouterr().err
