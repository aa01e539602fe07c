"""Where a grasp rollout's time goes, layer by layer, next to this CPU's matrix-product rate.

Why: the grasp tasks miss issue 5's speed goals (2.25 ms forward, 4.9 ms with AD per worker) by
3-4x; this shows how far the parts are from a floor: the U-Net's multiply-adds at the best GEMM
rate XLA reaches here. Single-threaded on one core (the throughput goal's worker), medians of
interleaved calls. Run: .venv/bin/python benchmarks/bench_grasp_floor.py  ->  results/grasp_floor.json
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
OUT = ROOT / "benchmarks" / "results" / "grasp_floor.json"
GOALS_MS = {"forward": 2.25, "with_ad_per_worker": 4.9}  # issue 5: half the paper's 4.5 ms; 4.9 ms
GEMM_SHAPES = ((1024, 1024, 1024), (144, 1568, 32), (841, 49, 32), (144, 64, 1568))


def interleaved_medians(fns: dict, repeats: int) -> dict:
    """Median wall ms of each zero-argument fn, after one warm-up call each, calls alternating."""
    import jax

    for fn in fns.values():
        jax.block_until_ready(fn())
    times = {k: [] for k in fns}
    for _ in range(repeats):
        for k, fn in fns.items():
            t0 = time.perf_counter()
            jax.block_until_ready(fn())
            times[k].append(time.perf_counter() - t0)
    return {k: 1e3 * statistics.median(v) for k, v in times.items()}


def unet_layers(net) -> list[tuple[str, tuple, tuple, int]]:
    """(name, input shape, weight shape, useful multiply-adds) of each conv layer of the U-Net,
    from its layout and info (stride, paddings); transposed convs count k*k*Cin*Cout per input."""
    from envs.policies.nets import _conv_out

    info, shapes = net.info, dict(net.layout.entries)
    k, s = info["kernel"], info["stride"]
    h = info["image_shape"][0]
    layers, sizes = [], [h]
    for i in range(3):
        w = shapes[f"enc{i}/w"]
        h_out = _conv_out(h, k, s)
        layers.append((f"enc{i}", (h, h, w[2]), w, h_out * h_out * k * k * w[2] * w[3]))
        h = h_out
        sizes.append(h)
    for i in range(3):
        w = shapes[f"dec{i}/w"]
        layers.append((f"dec{i}", (h, h, w[2]), w, h * h * k * k * w[2] * w[3]))
        h = sizes[2 - i]
    return layers


def measure(task_name: str, repeats: int) -> dict:
    import jax
    import jax.numpy as jnp

    from envs import make_task
    from envs.grasp import scene as gs
    from envs.grasp.task import KINDS, affordance_mse, policy_network, predict
    from envs.policies.nets import conv2d, conv_transpose2d

    task, net = make_task(task_name), policy_network()
    kind = KINDS[task_name]
    cfg = gs.render_config(kind)
    k_theta, k_phi = jax.random.split(jax.random.PRNGKey(0))  # bench_vision's theta and phi
    theta, phi = task.init_theta(k_theta, 1)[0], task.sample_phi(k_phi, 1)[0]
    obs = jax.jit(lambda p: gs.observe(kind, p, cfg))(phi)

    def unet_mse(th, depth):
        return affordance_mse(obs.affordance, predict(net, th, depth)[0])

    render_f = jax.jit(lambda p: gs.observe(kind, p, cfg))
    unet_f = jax.jit(lambda th, d: predict(net, th, d))
    unet_g = jax.jit(jax.value_and_grad(unet_mse, argnums=(0, 1)))
    cost_f = jax.jit(task.cost)
    cost_g = jax.jit(jax.value_and_grad(task.cost, argnums=(0, 1)))
    fns = {"render_forward": lambda: render_f(phi), "unet_forward": lambda: unet_f(theta, obs.depth),
           "unet_value_and_grad": lambda: unet_g(theta, obs.depth),
           "cost_forward": lambda: cost_f(theta, phi), "cost_value_and_grad": lambda: cost_g(theta, phi)}
    layers, macs = unet_layers(net), {}
    key = jax.random.PRNGKey(1)
    for name, x_shape, w_shape, n in layers:
        pad = net.info["output_paddings"][int(name[-1])]
        s = net.info["stride"]
        impl = net.info["layer_impls"].get(name, "patches")  # as the U-Net runs this layer
        layer = (lambda x, w: conv2d(x, w, 0.0, s)) if name.startswith("enc") else (
            lambda x, w, p=pad, i=impl: conv_transpose2d(x, w, 0.0, s, p, i))
        x, w = jax.random.normal(key, x_shape), 0.01 * jax.random.normal(key, w_shape)
        fwd = jax.jit(layer)
        grad = jax.jit(jax.grad(lambda x, w, f=layer: jnp.sum(f(x, w) ** 2), argnums=(0, 1)))
        fns[f"{name}_forward"] = lambda f=fwd, x=x, w=w: f(x, w)
        fns[f"{name}_forward_and_grad"] = lambda g=grad, x=x, w=w: g(x, w)
        macs[name] = {"input": list(x_shape), "kernel": list(w_shape), "multiply_adds": n,
                      "impl": impl}
    ms = interleaved_medians(fns, repeats)
    unet_flop = 2 * sum(v["multiply_adds"] for v in macs.values())
    for name in macs:
        macs[name]["forward_gflop_per_s"] = 2 * macs[name]["multiply_adds"] / ms[f"{name}_forward"] / 1e6
    return {"ms": ms, "layers": macs, "unet_forward_flop": unet_flop}


def gemm_rates(repeats: int) -> dict:
    """GFLOP/s of one jitted f32 matrix product per (m, k, n): the rate a conv written as a
    patch matrix product could reach at most; the U-Net shapes are enc1's and dec1's."""
    import jax

    out = {}
    for m, k, n in GEMM_SHAPES:
        a = jax.random.normal(jax.random.PRNGKey(0), (m, k))
        b = jax.random.normal(jax.random.PRNGKey(1), (k, n))
        f = jax.jit(lambda a, b: a @ b)
        ms = interleaved_medians({"gemm": lambda: f(a, b)}, max(5, repeats // (20 if m > 512 else 1)))
        out[f"{m}x{k}x{n}"] = {"ms": ms["gemm"], "gflop_per_s": 2 * m * k * n / ms["gemm"] / 1e6}
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=50)
    parser.add_argument("--tasks", default="grasp_box,grasp_mug")
    parser.add_argument("--pinned", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    from bench_vision import pinned_or_rerun, write_pinned_results

    if (status := pinned_or_rerun(__file__, args.pinned)) is not None:
        return status  # the pinned rerun's
    load = os.getloadavg()
    gemm = gemm_rates(args.repeats)
    best = max(g["gflop_per_s"] for g in gemm.values())
    results = {}
    for name in args.tasks.split(","):
        r = results[name] = measure(name, args.repeats)
        ms, flop = r["ms"], r["unet_forward_flop"]
        r["floor_ms"] = {  # U-Net multiply-adds at the best GEMM rate; backward = 2x forward
            "unet_forward": flop / best / 1e6, "unet_value_and_grad": 3 * flop / best / 1e6}
        print(f"{name}: forward {ms['cost_forward']:.2f} ms (render {ms['render_forward']:.2f}, "
              f"U-Net {ms['unet_forward']:.2f}; U-Net floor {r['floor_ms']['unet_forward']:.2f}), "
              f"value_and_grad {ms['cost_value_and_grad']:.2f} ms (U-Net "
              f"{ms['unet_value_and_grad']:.2f}; floor {r['floor_ms']['unet_value_and_grad']:.2f}); "
              + ", ".join(f"{k} {v['forward_gflop_per_s']:.1f}" for k, v in r["layers"].items())
              + " GFLOP/s", flush=True)
    print("GEMM GFLOP/s: " + ", ".join(f"{k} {v['gflop_per_s']:.1f}" for k, v in gemm.items()))
    write_pinned_results(OUT, "grasp_time_by_part_vs_gemm_floor", args.repeats, load, results,
                         goals_ms=GOALS_MS, gemm=gemm)
    return 0


if __name__ == "__main__":
    sys.exit(main())
