"""What resuming a run, a sweep and a study share: reading its record and checking what may change.

Each keeps its own record (a run's checkpoint.npz, a sweep's sweep.json, a study's study.json)
and its own notion of a finished part (a round, a cell, a task's sweep); the checks are one here.
"""

from __future__ import annotations

import copy
import json
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

from pipeline.config import ConfigError, OutputConfig, parse_override, set_dotted
from pipeline.runtime import project_dir


def read_record(path: Path, missing: str) -> dict[str, Any]:
    """The JSON record at `path`; ConfigError `missing` when there is none."""
    if not path.exists():
        raise ConfigError(missing)
    return json.loads(path.read_text())


def runs_root_of(overrides: Iterable[str]) -> Path:
    """Where a resumed run's folder is looked for: output.runs_dir=... among `overrides`, else
    the default (its own config is only known once it is found)."""
    given = dict(parse_override(text) for text in overrides)
    runs_dir = Path(str(given.get("output.runs_dir", OutputConfig().runs_dir)))
    return runs_dir if runs_dir.is_absolute() else project_dir() / runs_dir


def with_overrides(recorded: Mapping[str, Any], overrides: Iterable[str],
                   allowed: Sequence[str]) -> dict[str, Any]:
    """A copy of the recorded config with `overrides` applied, each checked against `allowed`
    (a field, or a section ending in '.'): a resumed part must compute what it would have."""
    data = copy.deepcopy(dict(recorded))
    for text in overrides:
        key, value = parse_override(text)
        if not any(key == f or (f.endswith(".") and key.startswith(f)) for f in allowed):
            raise ConfigError(f"resume: {key} cannot change when resuming (the result would differ "
                              f"from the interrupted run's); allowed: {', '.join(allowed)}")
        set_dotted(data, key, value)
    return data


def require_unchanged(what: str, recorded: Mapping[str, Any], given: Mapping[str, Any]) -> None:
    """ConfigError unless every field of `given` equals the record's (`what` ran those)."""
    if any(recorded[k] != v for k, v in given.items()):
        ran = ", ".join(f"{k} {recorded[k]}" for k in given)
        raise ConfigError(f"{what} ran {ran}: continue it with the same")
