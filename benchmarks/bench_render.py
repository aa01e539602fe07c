"""Renderer speed in a closed loop: a highway-like scene, 32x32 RGB-D, 60 steps, with and without
reverse-mode gradients (implicit differentiation at hit points) w.r.t. the other cars' positions.

Why: vision tasks render every simulation step, so this decides how many RADIUM rounds fit; the
figures sit next to the throwaway prototype's and the paper's GPU numbers (REFERENCE below).
Run: nice -n 10 .venv/bin/python benchmarks/bench_render.py [--quick] [--only=name,name]
(about 3 minutes per config on 2 cores, mostly compiling the gradient)
Results: bench-results/ (untracked), or benchmarks/results/ with RADIUM_BENCH_UPDATE=1 (results_dir.py).
"""

from __future__ import annotations

import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

from host_info import host_cpu
from results_dir import results_path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from envs.render import Box, Plane, RenderConfig, Scene, car, look_at, render_rgbd  # noqa: E402

REPEATS = 5
STEPS, DT = 60, 0.1
REFERENCE = {  # seconds per 60-step rollout
    "prototype_cpu_fast_bounds": {"forward": [0.14, 0.20], "gradient": [1.11, 1.75]},
    "prototype_cpu_paper_settings": {"forward": [0.27, 0.38], "gradient": [1.30, 2.0]},
    "paper_gpu_rtx_a4000": {"forward": 0.70, "gradient": 1.72},
}
CONFIGS = {
    # ground hit analytically, rays above the car tops are sky, 48 march steps
    "fast_bounds": RenderConfig(width=32, height=32, march_steps=48, shadow_steps=40,
                                sharpness=100.0, max_dist=30.0, scene_top=3.0),
    # the reference code's budget: 200 march steps, 40 shadow steps, no sky slab
    "paper_settings": RenderConfig(width=32, height=32, march_steps=200, shadow_steps=40,
                                   sharpness=100.0, max_dist=30.0, scene_top=None),
    # fast bounds, primary rays marched on the exact min union (no exp per primitive)
    "fast_bounds_hard_min": RenderConfig(width=32, height=32, march_steps=48, shadow_steps=40,
                                         sharpness=100.0, max_dist=30.0, scene_top=3.0,
                                         hard_min_march=True),
    # ... and a 16-step shadow march
    "fast_bounds_hard_min_shadow16": RenderConfig(width=32, height=32, march_steps=48,
                                                  shadow_steps=16, sharpness=100.0,
                                                  max_dist=30.0, scene_top=3.0,
                                                  hard_min_march=True),
}


def f32(*v):
    return jnp.asarray(v, jnp.float32)


def highway_scene(ego_pose, other_poses) -> Scene:
    """Ground, two walls (y = +-8), the ego car and the other cars (poses (3,) each)."""
    walls = tuple(Box(f32(0.0, s * 8.0, 1.5), f32(100.0, 0.5, 1.5), jnp.float32(0.3),
                      f32(0.6, 0.6, 0.6)) for s in (1.0, -1.0))
    ground = Plane(f32(0, 0, 0), f32(0, 0, 1), f32(0.45, 0.45, 0.45), checker=2.5)
    colors = ((0.2, 0.4, 0.9), (0.1, 0.8, 0.2))
    cars = (car(ego_pose, (1.0, 0.5, 0.1)),) + tuple(car(p, c) for p, c in zip(other_poses, colors))
    return Scene(walls + cars, ground)


def make_rollout(cfg: RenderConfig):
    """loss(phi (2, 2) offsets of the other cars, w (32, 32, 4) linear read-out) over 60 steps:
    render from a chase camera, steer the ego by tanh of a linear read-out of the image."""
    light = f32(-0.2, -1.0, 1.5)

    def step(carry, t):
        ego, phi, w = carry
        others = jnp.stack([f32(-90.0, -3.0) + phi[0] + t * DT * f32(7.0, 0.0),
                            f32(-70.0, 3.0) + phi[1] + t * DT * f32(8.0, 0.0)])
        poses = [jnp.concatenate([others[i], jnp.zeros(1, jnp.float32)]) for i in range(2)]
        x, y, yaw, v = ego
        fwd = jnp.stack([jnp.cos(yaw), jnp.sin(yaw), 0.0])
        pos = jnp.stack([x, y, 0.0])
        cam = look_at(pos - 6.0 * fwd + f32(0, 0, 3.0), pos + 10.0 * fwd + f32(0, 0, 0.5),
                      fov_y=jnp.pi / 3)
        img = render_rgbd(highway_scene(jnp.stack([x, y, yaw]), poses), cam, light, cfg)
        obs = jnp.concatenate([img.depth[..., None] / cfg.max_dist, img.rgb], axis=-1)
        feature = jnp.sum(w * obs)
        delta = 0.1 * jnp.tanh(feature)
        ego = jnp.stack([x + v * jnp.cos(yaw) * DT, y + v * jnp.sin(yaw) * DT,
                         yaw + v * jnp.tan(delta) * DT, v])
        return (ego, phi, w), feature

    def loss(phi, w):
        ego0 = f32(-100.0, -3.0, 0.0, 10.0)
        _, feats = jax.lax.scan(step, (ego0, phi, w), jnp.arange(STEPS, dtype=jnp.float32))
        return jnp.sum(feats ** 2) / STEPS

    return loss


def timed(fn, *args, repeats=REPEATS):
    """(median wall s, first-call wall s, all wall s, median process CPU s): on a shared host the
    CPU time is the steadier figure (these kernels run on one core)."""
    t0 = time.perf_counter()
    jax.block_until_ready(fn(*args))
    compile_s = time.perf_counter() - t0
    times, cpu = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return statistics.median(times), compile_s, times, statistics.median(cpu)


def main(quick: bool = False, only: list[str] | None = None) -> dict:
    load_at_start = os.getloadavg()  # other jobs on a shared host slow every figure down
    phi = jnp.zeros((2, 2), jnp.float32)
    w = jax.random.normal(jax.random.PRNGKey(0), (32, 32, 4), jnp.float32) * 0.01
    results = {}
    names = ["fast_bounds"] if quick else (only or list(CONFIGS))
    for name in names:
        loss = make_rollout(CONFIGS[name])
        fwd = jax.jit(loss)
        grad = jax.jit(jax.value_and_grad(loss))
        f_med, f_comp, f_all, f_cpu = timed(fwd, phi, w)
        g_med, g_comp, g_all, g_cpu = timed(grad, phi, w)
        value, g = grad(phi, w)
        results[name] = dict(
            config=dict(vars(CONFIGS[name])), forward_s=f_med, gradient_s=g_med,
            forward_all_s=f_all, gradient_all_s=g_all, forward_cpu_s=f_cpu,
            gradient_cpu_s=g_cpu, compile_forward_s=f_comp, compile_gradient_s=g_comp,
            loss=float(value),
            grad_phi=np.asarray(g).tolist(), grad_finite=bool(np.all(np.isfinite(g))))
        print(f"{name:15s} forward {f_med:.3f} s (cpu {f_cpu:.3f})  with gradient {g_med:.3f} s "
              f"(cpu {g_cpu:.3f})  "
              f"(compile {f_comp:.1f} s / {g_comp:.1f} s)  dloss/dphi {np.asarray(g).ravel()}",
              flush=True)
    out = dict(benchmark="render_highway_closed_loop", steps=STEPS, image="32x32 RGB-D",
               scene="ground + 2 walls + 3 cars (2 rounded boxes + 4 cylinders each)",
               gradient="reverse mode w.r.t. the 2 other cars' (x, y) offsets; implicit "
                        "differentiation at hit points, shadow march differentiated step by step",
               repeats=REPEATS, statistic="median", load_average_at_start=load_at_start, cpu=host_cpu(),
               results=results, reference=REFERENCE,
               machine=dict(platform=platform.platform(), cpus=os.cpu_count(),
                            jax=jax.__version__, device=str(jax.devices()[0])))
    path = results_path("render_quick.json" if quick else "render.json")
    if only and path.exists():  # a partial run adds its configs to the earlier figures
        earlier = json.loads(path.read_text())
        results = {**earlier.get("results", {}), **results}
        out["results"] = results
    path.write_text(json.dumps(out, indent=2))
    print(f"wrote {path}")
    return out


if __name__ == "__main__":
    picked = [a.split("=", 1)[1].split(",") for a in sys.argv[1:] if a.startswith("--only=")]
    main(quick="--quick" in sys.argv, only=picked[0] if picked else None)
