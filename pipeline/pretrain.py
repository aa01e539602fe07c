"""`make pretrain TASK=highway`: train a vision task's initial policy theta0 and ship it.

Why: theta0 must be reproducible. The task family's `pretrain` (envs/<family>/pretrain.py) does
the training; this writes envs/weights/<task>.npz atomically and logs the run to MLflow.
"""

from __future__ import annotations

import json
import shutil
import tempfile
import time
from pathlib import Path

import jax
import numpy as np


def run_pretrain(task_name: str, seed: int = 0, quick: bool = False, out: Path | None = None,
                 tracking: bool = True, tracking_uri: str | None = None) -> dict:
    """Train, check the result is finite and of the task's size, save, log. Returns the info."""
    from envs.registry import pretrainer
    from envs.weights import save_theta0, weights_path
    from pipeline.runtime import configure_jax
    from pipeline.tracking import default_tracking_uri, make_tracker

    configure_jax()
    train = pretrainer(task_name)
    tracker = make_tracker(tracking, tracking_uri or default_tracking_uri(), "radium-pretrain",
                           f"pretrain-{task_name}-seed{seed}{'-quick' if quick else ''}",
                           tags={"task": task_name})
    status = "FAILED"
    try:
        tracker.log_params({"task": task_name, "seed": seed, "quick": quick})
        start = time.perf_counter()
        theta, info = train(task_name, jax.random.PRNGKey(seed), quick=quick)
        theta = np.asarray(theta, np.float32)
        if theta.ndim != 1 or not np.all(np.isfinite(theta)):
            raise ValueError(f"pretrain({task_name!r}) returned theta of shape {theta.shape} "
                             "with non-finite entries" if theta.ndim == 1 else
                             f"pretrain({task_name!r}) returned theta of shape {theta.shape}, not (size,)")
        info = dict(info, task=task_name, seed=seed, quick=quick, size=int(theta.size),
                    seconds=round(time.perf_counter() - start, 1))
        path = save_theta0(out or weights_path(task_name), theta, info)
        tracker.log_metrics({k: float(v) for k, v in info.items()
                             if isinstance(v, (int, float)) and not isinstance(v, bool)}, step=0)
        with tempfile.TemporaryDirectory() as tmp:
            (Path(tmp) / "pretrain_info.json").write_text(json.dumps(info, indent=2, sort_keys=True))
            shutil.copy(path, Path(tmp) / path.name)
            tracker.log_artifacts(Path(tmp))
        status = "FINISHED"
        return dict(info, path=str(path))
    finally:
        tracker.end(status)
