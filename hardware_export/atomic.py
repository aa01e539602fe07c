"""Atomic JSON files for run folders and bundles (atomic_path itself lives in envs.atomic)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from envs.atomic import atomic_path

__all__ = ["atomic_path", "json_default", "write_json"]


def write_json(path: str | Path, data: Any) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(data, indent=2, sort_keys=False, default=json_default) + "\n")


def json_default(value):
    """JSON for numpy scalars and arrays and paths (json.dumps(default=...))."""
    import numpy as np

    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")
