"""`make render TASK=...`: a PNG of what a vision task's policy sees, for a prior sample of phi.

Why: a person should look at the policy's input before trusting a run. The sheet shows the
camera at a few times of one closed-loop rollout of theta0 (RGB row, depth row below).
"""

from __future__ import annotations

from pathlib import Path

import jax
import numpy as np

from envs.render.png import to_uint8, write_png

CAMERA_KEYS = ("camera_rgb", "camera_depth")
# Further per-pixel outputs in [0, 1] shown below the camera rows when a task has them.
EXTRA_IMAGE_KEYS = ("affordance_true", "affordance_pred")


class NotAVisionTaskError(ValueError):
    pass


def camera_frames(outcome) -> dict[str, np.ndarray]:
    """The camera arrays of a simulate() outcome: camera_rgb (T, H, W, 3), camera_depth (T, H, W),
    and any EXTRA_IMAGE_KEYS (T, H, W) in [0, 1]."""
    return {k: np.asarray(outcome[k]) for k in CAMERA_KEYS + EXTRA_IMAGE_KEYS if k in outcome}


def contact_sheet(frames: dict[str, np.ndarray], columns: int = 6, scale: int = 8,
                  gap: int = 2) -> np.ndarray:
    """uint8 (rows * (H s + gap), columns * (W s + gap), 3): `columns` evenly spaced times, one
    row per camera key (depth scaled over the whole rollout, near = bright; extra images: value
    0 = black, 1 = white)."""
    rows = []
    for key in CAMERA_KEYS + EXTRA_IMAGE_KEYS:
        if key not in frames:
            continue
        seq = frames[key]
        times = np.unique(np.linspace(0, len(seq) - 1, columns).round().astype(int))
        lo = hi = None
        if key == "camera_depth":
            hit = seq[seq > 0]
            lo, hi = (float(hit.min()), float(hit.max())) if hit.size else (0.0, 1.0)
        tiles = []
        for t in times:
            frame = seq[t]
            if key in EXTRA_IMAGE_KEYS:
                frame = np.repeat(frame[..., None], 3, axis=-1)  # as grey RGB: bright = high
            img = to_uint8(frame, lo, hi)
            if img.ndim == 2:
                img = np.repeat(img[..., None], 3, axis=-1)
            img = img.repeat(scale, 0).repeat(scale, 1)
            tiles.append(np.pad(img, ((0, gap), (0, gap), (0, 0)), constant_values=255))
        rows.append(np.concatenate(tiles, axis=1))
    if not any(k in frames for k in CAMERA_KEYS):
        raise NotAVisionTaskError("the outcome has no camera images")
    width = max(r.shape[1] for r in rows)
    rows = [np.pad(r, ((0, 0), (0, width - r.shape[1]), (0, 0)), constant_values=255) for r in rows]
    return np.concatenate(rows, axis=0)


def render_task_view(task_name: str, out: Path, seed: int = 0, theta=None, phi=None,
                     columns: int = 6, scale: int = 8) -> dict:
    """Simulate theta (default theta0) on phi (default a prior sample drawn with `seed`) and write
    the contact sheet to `out` (atomically). Returns {path, cost, frames, shape}."""
    from envs import make_task

    task = make_task(task_name)
    k_theta, k_phi = jax.random.split(jax.random.PRNGKey(seed))
    theta = task.init_theta(k_theta, 1)[0] if theta is None else theta
    phi = task.sample_phi(k_phi, 1)[0] if phi is None else phi
    outcome = jax.jit(task.simulate)(theta, phi)
    frames = camera_frames(outcome)
    if not any(k in frames for k in CAMERA_KEYS):
        raise NotAVisionTaskError(f"task {task_name!r} has no camera: simulate() returns no "
                                  f"{' or '.join(CAMERA_KEYS)}")
    sheet = contact_sheet(frames, columns=columns, scale=scale)
    path = write_png(out, sheet)
    first = next(iter(frames.values()))
    return {"path": str(path), "cost": float(outcome["cost"]), "frames": int(first.shape[0]),
            "image_shape": list(first.shape[1:3]), "failure": bool(float(outcome["cost"]) > task.failure_level)}


def has_camera(task) -> bool:
    """Whether task.simulate returns camera images (traced abstractly: nothing is computed)."""
    import jax.numpy as jnp

    shapes = jax.eval_shape(task.simulate, jnp.zeros(task.theta_dim, jnp.float32),
                            jnp.zeros(task.phi_dim, jnp.float32))
    return any(k in shapes for k in CAMERA_KEYS)


def write_run_views(run_dir: Path, task, theta0, final_theta, phis, final_costs) -> list[Path]:
    """views/{initial,repaired}_worst_failure.png in a run folder: the camera of theta0 and of the
    repaired policy on the failure population member that is worst for the repaired policy."""
    phi = np.asarray(phis)[int(np.argmax(np.asarray(final_costs)))]
    simulate = jax.jit(task.simulate)
    paths = []
    for label, theta in (("initial", theta0), ("repaired", final_theta)):
        frames = camera_frames(simulate(theta, phi))
        paths.append(write_png(Path(run_dir) / "views" / f"{label}_worst_failure.png",
                               contact_sheet(frames)))
    return paths
