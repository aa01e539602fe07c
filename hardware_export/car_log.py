"""Logged runs of the 1/10-scale car: a CSV of the ego's and the other cars' poses over time.

Why: car-analyze scores what the lab recorded, so every line is checked and a malformed one is
refused as LogError naming the file and the line (the format is in the car bundle's README).
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable

import numpy as np

KEY_COLUMNS = ("scenario", "policy", "t")


class LogError(ValueError):
    """A log line that cannot be read or scored: path and 1-based line number in the message
    (no line for a file that cannot be opened)."""

    def __init__(self, path: str | Path, line: int | None, message: str):
        super().__init__(f"{path}:{line}: {message}" if line is not None else f"{path}: {message}")
        self.path, self.line = str(path), line


def pose_columns(n_cars: int) -> list[str]:
    """The pose columns of a log: the ego's, then car0 .. car<n-1>'s x, y, yaw."""
    names = ["ego"] + [f"car{i}" for i in range(n_cars)]
    return [f"{name}_{axis}" for name in names for axis in ("x", "y", "yaw")]


@dataclass
class LoggedRun:
    """One policy's run on one scenario: poses per logged time, and where its rows are (no lines
    for a run read from a bag: hardware_export.car_rosbag)."""

    path: str
    scenario: int
    policy: str
    t: np.ndarray          # (K,) s since the policy's first action, increasing
    ego: np.ndarray        # (K, 3) x m, y m, yaw rad, track frame
    others: np.ndarray     # (K, cars, 3)
    first_line: int | None
    last_line: int | None


def read_car_log(path: str | Path, n_cars: int, scenarios: int,
                 policies: Iterable[str]) -> list[LoggedRun]:
    """Every run in the log at `path`, in order of first appearance; LogError names the first
    bad line (missing column, wrong field count, non-number, unknown scenario or policy, a time
    that does not increase within its run)."""
    path = Path(path)
    policies = tuple(policies)
    try:
        handle = open(path, newline="")
    except OSError as err:
        raise LogError(path, None, f"cannot open ({err.strerror})") from None
    with handle:
        reader = csv.reader(handle)
        try:
            header = next(reader, None)
            if header is None:
                raise LogError(path, 1, "empty file; expected a header line with columns "
                               + ", ".join(KEY_COLUMNS + tuple(pose_columns(n_cars))))
            header = [h.strip() for h in header]
            index = _column_index(path, header, n_cars)
            rows: dict[tuple[int, str], list] = {}
            for fields in reader:
                line = reader.line_num
                if not fields or (len(fields) == 1 and not fields[0].strip()):
                    continue  # a blank line carries no sample
                if len(fields) != len(header):
                    raise LogError(path, line, f"{len(fields)} fields, the header has "
                                   f"{len(header)} (truncated row or stray separator)")
                key = _run_key(path, line, fields, index, scenarios, policies)
                values = [_number(path, line, name, fields[index[name]])
                          for name in ("t",) + tuple(pose_columns(n_cars))]
                samples = rows.setdefault(key, [])
                if samples and values[0] <= samples[-1][1][0]:
                    raise LogError(path, line, f"t = {values[0]:g} s does not increase within "
                                   f"scenario {key[0]} policy {key[1]} (previous sample "
                                   f"t = {samples[-1][1][0]:g} s at line {samples[-1][0]})")
                samples.append((line, values))
        except csv.Error as err:
            raise LogError(path, reader.line_num, f"not CSV ({err})") from None
        except UnicodeDecodeError as err:
            raise LogError(path, reader.line_num + 1, f"not UTF-8 text ({err.reason})") from None
    if not rows:
        raise LogError(path, 2, "no data rows after the header")
    runs = []
    for (scenario, policy), samples in rows.items():
        values = np.asarray([v for _, v in samples], np.float64)
        poses = values[:, 1:].reshape(len(samples), n_cars + 1, 3)
        runs.append(LoggedRun(str(path), scenario, policy, values[:, 0], poses[:, 0], poses[:, 1:],
                              samples[0][0], samples[-1][0]))
    return runs


def _column_index(path: Path, header: list[str], n_cars: int) -> dict[str, int]:
    seen: dict[str, int] = {}
    for i, name in enumerate(header):
        if name in seen:
            raise LogError(path, 1, f"column {name!r} appears twice in the header")
        seen[name] = i
    needed = list(KEY_COLUMNS) + pose_columns(n_cars)
    missing = [name for name in needed if name not in seen]
    if missing:
        raise LogError(path, 1, f"missing column(s) {', '.join(missing)}; a log of this bundle "
                       f"has columns {', '.join(needed)}")
    return seen


def _run_key(path: Path, line: int, fields: list[str], index: dict[str, int], scenarios: int,
             policies: tuple[str, ...]) -> tuple[int, str]:
    raw = fields[index["scenario"]].strip()
    try:
        scenario = int(raw)
    except ValueError:
        raise LogError(path, line, f"column scenario: {raw!r} is not a scenario id "
                       f"(an integer 0 .. {scenarios - 1})") from None
    if not 0 <= scenario < scenarios:
        raise LogError(path, line, f"column scenario: {scenario} is not in this bundle "
                       f"(ids 0 .. {scenarios - 1})")
    policy = fields[index["policy"]].strip()
    if policy not in policies:
        raise LogError(path, line, f"column policy: {policy!r} is not one of {list(policies)}")
    return scenario, policy


def _number(path: Path, line: int, name: str, raw: str) -> float:
    try:
        value = float(raw)
    except ValueError:
        raise LogError(path, line, f"column {name}: {raw.strip()!r} is not a number") from None
    if not math.isfinite(value):
        raise LogError(path, line, f"column {name}: {raw.strip()!r} is not a finite number")
    return value
