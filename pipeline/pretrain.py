"""`make pretrain TASK=highway`: train a vision task's initial policy theta0 and ship it.

Why: theta0 must be reproducible. The task family's `pretrain` (envs/<family>/pretrain.py) does
the training; this writes envs/weights/<task>.npz atomically and logs the run to MLflow.
`--check` trains into a temporary file instead and compares it with the shipped one: bit for bit,
and, since another CPU rounds differently, by the two policies' failures on the same test scenes.
"""

from __future__ import annotations

import json
import math
import shutil
import tempfile
import time
from pathlib import Path

import jax
import numpy as np


def compare_theta0(trained: Path, reference: Path) -> dict:
    """How a freshly trained weights file's theta differs from a reference file's (the shipped
    one): `reproduced` is True only when every float32 is equal, bit for bit."""
    with np.load(trained, allow_pickle=False) as a, np.load(reference, allow_pickle=False) as b:
        for path, data in ((trained, a), (reference, b)):
            if "theta" not in data:
                raise ValueError(f"{path}: no array 'theta' (found {sorted(data)})")
        new, old = np.asarray(a["theta"], np.float32), np.asarray(b["theta"], np.float32)
        ref_info = json.loads(str(b["info"])) if "info" in b else {}
    if new.shape != old.shape:
        return {"reproduced": False, "reference": str(reference),
                "reason": f"theta shape {new.shape} != reference {old.shape}"}
    diff = np.abs(new.astype(np.float64) - old.astype(np.float64))
    same = new.view(np.uint32) == old.view(np.uint32)
    return {"reproduced": bool(same.all()), "reference": str(reference),
            "differing_entries": int((~same).sum()), "entries": int(new.size),
            "max_abs_diff": float(diff.max()), "l2_diff": float(np.sqrt((diff ** 2).sum())),
            "reference_failure_rate": ref_info.get("failure_rate", ref_info.get("test_failure_rate"))}


def mcnemar_exact_p(only_first: int, only_second: int) -> float:
    """Two-sided exact McNemar p of paired pass/fail outcomes: the scenes where only the first
    policy fails against those where only the second does, under Binomial(n, 1/2)."""
    n, k = only_first + only_second, min(only_first, only_second)
    if n == 0:
        return 1.0
    tail = sum(math.comb(n, i) for i in range(k + 1)) / 2.0 ** n
    return min(1.0, 2.0 * tail)


def compare_on_test_set(task_name: str, trained: np.ndarray, reference: np.ndarray,
                        samples: int, seed: int = 0) -> dict:
    """Both policies scored on this machine on the same `samples` prior draws (the experiments'
    test set of `seed`, so 1000 gives their "before" rate of the shipped file).

    Why: XLA rounds differently on another CPU, and training amplifies the last bits, so a
    retrain elsewhere is never bit for bit equal; what must reproduce is the policy's competence.
    Paired scenes make McNemar's exact test the fair comparison."""
    from envs import make_task
    from pipeline.config import config_path, load_config
    from pipeline.evaluator import policy_costs_fn
    from radium_core.keys import init_keys

    if samples < 1:
        raise ValueError(f"--check-samples must be a positive count, got {samples}")
    task = make_task(task_name)
    batch = load_config(task_name).evaluation.batch_size if config_path(task_name).is_file() else 0
    phis = task.sample_phi(init_keys(seed).test_set, samples)
    costs = policy_costs_fn(task_name, batch)
    fails = {}
    for label, theta in (("trained", trained), ("reference", reference)):
        j = np.asarray(costs(jax.numpy.asarray(theta, jax.numpy.float32), phis))
        if not np.all(np.isfinite(j)):
            raise ValueError(f"check: the {label} policy's cost is not finite on "
                             f"{int((~np.isfinite(j)).sum())} of {samples} test scenes")
        fails[label] = j > task.failure_level
    only_trained = int((fails["trained"] & ~fails["reference"]).sum())
    only_reference = int((fails["reference"] & ~fails["trained"]).sum())
    p = mcnemar_exact_p(only_trained, only_reference)
    return {"test_samples": samples, "test_seed": seed,
            "trained_failure_rate": float(fails["trained"].mean()),
            "reference_failure_rate_here": float(fails["reference"].mean()),
            "only_trained_fails": only_trained, "only_reference_fails": only_reference,
            "mcnemar_p": p, "same_failure_rate": p >= 0.05}


def check_verdict(check: dict) -> str:
    """"bitwise" (every float32 equal), "within sampling error" (McNemar p >= 0.05 on the test
    scenes) or "different"."""
    if check["reproduced"]:
        return "bitwise"
    scenes = check.get("test_set")
    return "within sampling error" if scenes and scenes["same_failure_rate"] else "different"


def run_pretrain(task_name: str, seed: int = 0, quick: bool = False, out: Path | None = None,
                 tracking: bool = True, tracking_uri: str | None = None,
                 check: Path | None = None, check_samples: int = 1000) -> dict:
    """Train, check the result is finite and of the task's size, save, log. Returns the info.
    With `check` (a reference weights file), nothing is written to `out` unless it is given: the
    result goes to a temporary file, is compared with `check` (bit for bit; if not, both scored on
    `check_samples` test scenes), and info["check"] says how, its "verdict" in one word."""
    from envs.registry import pretrainer
    from envs.weights import save_theta0, weights_path
    from pipeline.runtime import configure_jax
    from pipeline.tracking import default_tracking_uri, make_tracker

    configure_jax()
    train = pretrainer(task_name)
    if check_samples < 1:  # before the training, not after it
        raise ValueError(f"--check-samples must be a positive count, got {check_samples}")
    if check is not None:
        check = Path(check)
        if not check.is_file():
            raise FileNotFoundError(f"--check: no reference weights file {check}")
    scratch = tempfile.TemporaryDirectory(prefix="radium-pretrain-") if check and not out else None
    if scratch is not None:
        out = Path(scratch.name) / f"{task_name}.npz"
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
        if check is not None:
            info["check"] = compare_theta0(path, check)
            if not info["check"]["reproduced"] and "differing_entries" in info["check"]:
                with np.load(check, allow_pickle=False) as ref:
                    reference = np.asarray(ref["theta"], np.float32)
                info["check"]["test_set"] = compare_on_test_set(task_name, theta, reference,
                                                                check_samples)
            info["check"]["verdict"] = check_verdict(info["check"])
            tracker.set_tags({"reproduced": str(info["check"]["reproduced"]).lower(),
                              "check_verdict": info["check"]["verdict"]})
        tracker.log_metrics({k: float(v) for k, v in info.items()
                             if isinstance(v, (int, float)) and not isinstance(v, bool)}, step=0)
        with tempfile.TemporaryDirectory() as tmp:
            (Path(tmp) / "pretrain_info.json").write_text(json.dumps(info, indent=2, sort_keys=True))
            shutil.copy(path, Path(tmp) / path.name)
            tracker.log_artifacts(Path(tmp))
        status = "FINISHED"
        return dict(info, path=None if scratch else str(path))
    finally:
        tracker.end(status)
        if scratch is not None:
            scratch.cleanup()
