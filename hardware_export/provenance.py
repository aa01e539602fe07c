"""Where a run or a bundle came from: the config's hash, the code's git revision, package versions.

Why here: the run folder (pipeline) and the bundle (hardware_export) record the same provenance,
and imports point one way (pipeline uses hardware_export), so both take it from this module.
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import json
import platform
import subprocess
from pathlib import Path
from typing import Any

DEPENDENCIES = ("radium-pipeline", "jax", "jaxlib", "optax", "numpy", "ray", "mlflow", "pandas",
                "pyarrow", "pyyaml", "rich", "scipy", "pypower")


def config_hash(config_dict: dict[str, Any]) -> str:
    """SHA-256 of the config's canonical JSON: a resumed run must carry on with the same config,
    and a bundle's manifest must hold the config it names."""
    text = json.dumps(config_dict, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode()).hexdigest()


def versions() -> dict[str, str]:
    """Python's and every dependency's installed version ("not installed" where missing)."""
    out = {"python": platform.python_version()}
    for name in DEPENDENCIES:
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


def git_revision() -> str | None:
    """HEAD of the project's checkout, "-dirty" if tracked files changed; None outside git."""
    try:
        root = Path(__file__).resolve().parent.parent
        sha = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True,
                             text=True, timeout=5)
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=root,
                               capture_output=True, text=True, timeout=5)
        if sha.returncode:
            return None
        return sha.stdout.strip() + ("-dirty" if dirty.stdout.strip() else "")
    except (OSError, subprocess.SubprocessError):
        return None
