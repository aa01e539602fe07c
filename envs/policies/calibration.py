"""Pick one scalar knob of a trained policy so that it fails a target share of prior draws.

Why: a theta0 that fails nowhere leaves nothing to repair, and a knob fixed once (such as an
offset on an output bias) is tuned to one host's trained weights; searching it per run is not.
"""

from __future__ import annotations

from typing import Callable, NamedTuple


class Calibration(NamedTuple):
    """The chosen knob value, its failure rate, whether that is within tolerance of the target,
    and every (value, failure rate) evaluated, in order."""
    value: float
    failure_rate: float
    within_tolerance: bool
    trace: tuple[tuple[float, float], ...]


def bisect_to_target_rate(failure_rate_at: Callable[[float], float], target: float, *,
                          start: float, low: float, high: float, tolerance: float,
                          max_evaluations: int) -> Calibration:
    """Bisection on a knob whose failure rate grows with its value: evaluate `start`, then halve
    [start, high] (rate below target) or [low, start] (above) until a rate is within `tolerance`
    of `target` or `max_evaluations` are spent. Returns the evaluated value nearest the target
    (ties: the latest, nearest the crossing); failure_rate_at is called once per evaluation."""
    if not 0.0 < target < 1.0:
        raise ValueError(f"target failure rate must be in (0, 1), got {target}")
    if not low <= start <= high or low == high:
        raise ValueError(f"need low <= start <= high and low < high, got {low}, {start}, {high}")
    if tolerance < 0.0 or max_evaluations < 1:
        raise ValueError(f"need tolerance >= 0 and max_evaluations >= 1, got {tolerance}, "
                         f"{max_evaluations}")
    trace: list[tuple[float, float]] = []

    def evaluate(value: float) -> float:
        rate = float(failure_rate_at(value))
        if not 0.0 <= rate <= 1.0:
            raise ValueError(f"failure rate at knob value {value} is {rate}, not in [0, 1]")
        trace.append((value, rate))
        return rate

    rate = evaluate(start)
    lo, hi = (start, high) if rate < target else (low, start)
    while abs(rate - target) > tolerance and len(trace) < max_evaluations and lo < hi:
        middle = 0.5 * (lo + hi)
        rate = evaluate(middle)
        lo, hi = (middle, hi) if rate < target else (lo, middle)
    value, rate = min(reversed(trace), key=lambda vr: abs(vr[1] - target))  # ties: the latest
    return Calibration(value, rate, abs(rate - target) <= tolerance, tuple(trace))
