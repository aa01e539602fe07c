"""Shipped initial policies theta0 of the vision tasks: `envs/weights/<task>.npz`, no pickle.

Why: `make experiment TASK=highway` must work right after set-up; `make pretrain TASK=highway`
(pipeline/pretrain.py) reproduces the file. Each file holds `theta` (size,) float32 and `info`,
a JSON string (layout size, how it was trained, the measured test failure rate).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from envs.atomic import atomic_path

WEIGHTS_DIR = Path(__file__).resolve().parent


class MissingWeightsError(FileNotFoundError):
    pass


def weights_path(task: str) -> Path:
    return WEIGHTS_DIR / f"{task}.npz"


def load_theta0(task: str, size: int) -> tuple[np.ndarray, dict]:
    """(theta0 (size,) float32, info dict) of `task`; a clear error when missing or misshaped."""
    path = weights_path(task)
    if not path.is_file():
        raise MissingWeightsError(
            f"{path}: no pretrained policy for task {task!r}; run `make pretrain TASK={task}`")
    with np.load(path, allow_pickle=False) as data:
        if "theta" not in data or "info" not in data:
            raise ValueError(f"{path}: expected arrays 'theta' and 'info', found {sorted(data)}")
        theta = np.asarray(data["theta"], np.float32)
        info = json.loads(str(data["info"]))
    if theta.shape != (size,):
        raise ValueError(f"{path}: theta has shape {theta.shape}, task {task!r} needs ({size},); "
                         f"re-run `make pretrain TASK={task}`")
    if not np.all(np.isfinite(theta)):
        raise ValueError(f"{path}: theta has non-finite entries")
    return theta, info


def save_theta0(path: Path, theta: np.ndarray, info: dict) -> Path:
    """Write theta and info atomically (temporary file, then rename)."""
    # a unique temporary name: two `make pretrain` of one task at once do not share one file;
    # a file object, since np.savez appends .npz to a file name that lacks it
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        np.savez(f, theta=np.asarray(theta, np.float32), info=np.asarray(json.dumps(info, sort_keys=True)))
    return path


def resolve_theta0(task: str, theta0, size: int) -> tuple[np.ndarray, dict]:
    """A task factory's `theta0` argument: "pretrained" loads the shipped file (load_theta0), an
    array is used as is after a shape check. Returns (theta0 (size,) float32, info)."""
    if isinstance(theta0, str):
        if theta0 != "pretrained":
            raise ValueError(f"{task}: theta0 must be 'pretrained' or an array, got {theta0!r}")
        return load_theta0(task, size)
    arr = np.asarray(theta0, np.float32)
    if arr.shape != (size,):
        raise ValueError(f"{task}: theta0 has shape {arr.shape}, the policy needs ({size},)")
    return arr, {"source": "explicit array"}
