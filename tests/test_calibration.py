"""The knob search that sets intersection's theta0 failure rate: known answers on known curves."""

import math

import pytest

from envs.intersection import pretrain as ipretrain
from envs.policies.calibration import bisect_to_target_rate


def logistic(center: float, width: float):
    return lambda s: 1.0 / (1.0 + math.exp(-(s - center) / width))


def counted(rate_at):
    calls = []

    def f(s):
        calls.append(s)
        return rate_at(s)
    return f, calls


def test_bisection_finds_the_shift_of_a_known_logistic_curve():
    f, calls = counted(logistic(0.7, 0.05))
    cal = bisect_to_target_rate(f, 0.10, start=0.0, low=-1.0, high=2.0, tolerance=0.03,
                                max_evaluations=8)
    exact = 0.7 + 0.05 * math.log(0.1 / 0.9)           # 0.590: where the curve crosses 10 %
    assert cal.within_tolerance and abs(cal.failure_rate - 0.10) <= 0.03
    assert abs(cal.value - exact) < 0.03
    assert [v for v, _ in cal.trace] == calls and len(calls) <= 8
    assert calls[:3] == [0.0, 1.0, 0.5]                 # start, then halves of [start, high]


def test_a_rate_above_target_at_start_searches_below_it():
    cal = bisect_to_target_rate(logistic(-0.5, 0.05), 0.10, start=0.0, low=-1.0, high=2.0,
                                tolerance=0.03, max_evaluations=8)
    assert cal.within_tolerance and cal.value < -0.5
    assert [v for v, _ in cal.trace][:2] == [0.0, -0.5]


def test_start_within_tolerance_costs_one_evaluation():
    f, calls = counted(lambda s: 0.11)
    cal = bisect_to_target_rate(f, 0.10, start=0.0, low=-1.0, high=2.0, tolerance=0.03,
                                max_evaluations=8)
    assert calls == [0.0] and cal.value == 0.0 and cal.within_tolerance


def test_a_jump_past_the_tolerance_band_says_so_and_returns_the_nearest_value():
    step = lambda s: 1.0 if s >= 0.61 else 0.0          # noqa: E731
    cal = bisect_to_target_rate(step, 0.10, start=0.0, low=-1.0, high=2.0, tolerance=0.03,
                                max_evaluations=6)
    assert not cal.within_tolerance and len(cal.trace) == 6
    assert [v for v, _ in cal.trace] == [0.0, 1.0, 0.5, 0.75, 0.625, 0.5625]
    assert cal.failure_rate == 0.0                      # |0 - 0.1| < |1 - 0.1|
    assert cal.value == 0.5625                          # ties: the latest, nearest the jump


def test_bad_arguments_and_rates_name_the_problem():
    with pytest.raises(ValueError, match="target failure rate"):
        bisect_to_target_rate(lambda s: 0.0, 1.5, start=0.0, low=-1.0, high=1.0, tolerance=0.1,
                              max_evaluations=3)
    with pytest.raises(ValueError, match="low <= start <= high"):
        bisect_to_target_rate(lambda s: 0.0, 0.1, start=3.0, low=-1.0, high=1.0, tolerance=0.1,
                              max_evaluations=3)
    with pytest.raises(ValueError, match="max_evaluations"):
        bisect_to_target_rate(lambda s: 0.0, 0.1, start=0.0, low=-1.0, high=1.0, tolerance=0.1,
                              max_evaluations=0)
    with pytest.raises(ValueError, match="knob value 0.0 is nan"):
        bisect_to_target_rate(lambda s: float("nan"), 0.1, start=0.0, low=-1.0, high=1.0,
                              tolerance=0.1, max_evaluations=3)


def test_intersection_search_range_holds_its_start_and_target():
    low, start, high = ipretrain.ACCEL_BIAS_SHIFT_RANGE
    assert low < start <= high and 0.0 < ipretrain.TARGET_FAILURE_RATE < 1.0
    assert ipretrain.CALIBRATION_DRAWS % ipretrain.EVALUATION_CHUNK == 0
