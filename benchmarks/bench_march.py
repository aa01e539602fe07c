"""The compacted sphere-trace against the full fixed-budget march, side by side, on the grasp tasks.

Why: the grasp tasks turn on RenderConfig.march_compact_after (docs/render.md); this measures what
it buys in one process, interleaved (the host's speed drifts, so only the ratios compare across
runs): J forward, value_and_grad w.r.t. (theta, phi), and a vmapped batch of test samples.
Run: .venv/bin/python benchmarks/bench_march.py [--repeats 25]  ->  benchmarks/results/march.json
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
OUT = ROOT / "benchmarks" / "results" / "march.json"
TASKS = ("grasp_box", "grasp_mug")


def interleaved_medians(fns, args, repeats: int) -> list[float]:
    """Median wall seconds of each fn(*args), the calls alternating between fns."""
    import jax

    for fn in fns:
        jax.block_until_ready(fn(*args))
    times = [[] for _ in fns]
    for _ in range(repeats):
        for i, fn in enumerate(fns):
            t0 = time.perf_counter()
            jax.block_until_ready(fn(*args))
            times[i].append(time.perf_counter() - t0)
    return [statistics.median(t) for t in times]


def compare(name: str, repeats: int, batch: int) -> dict:
    import jax
    import jax.numpy as jnp

    import envs.grasp.scene as gs
    from envs import make_task
    from envs.grasp.task import KINDS, make_grasp_task
    from radium_core.keys import init_keys

    compacted = make_task(name)
    # the task's own render (the box's exact-min march included), only uncompacted
    full = make_grasp_task(name, render=gs.render_config(KINDS[name], march_compact_after=0,
                                                         march_restages=(), march_min_step=0.0))
    theta = compacted.init_theta(init_keys(0).init_theta, 1)[0]
    test_phis = compacted.sample_phi(init_keys(0).test_set, batch)
    k_phi = jax.random.split(jax.random.PRNGKey(0))[1]  # bench_vision's phi
    out = {"render": {"full": {"march_steps": full.metadata["render"]["march_steps"]},
                      "compacted": {k: compacted.metadata["render"][k]
                                    for k in ("march_steps", "march_compact_after", "march_chunk",
                                              "march_restages", "march_min_step")}}}
    cases = {"bench_vision_phi": compacted.sample_phi(k_phi, 1)[0], "test_sample_0": test_phis[0]}
    for label, phi in cases.items():
        fwd = interleaved_medians([jax.jit(t.cost) for t in (full, compacted)], (theta, phi), repeats)
        grad = interleaved_medians([jax.jit(jax.value_and_grad(t.cost, argnums=(0, 1)))
                                    for t in (full, compacted)], (theta, phi), repeats)
        out[label] = {"forward_s": fwd, "value_and_grad_s": grad,
                      "forward_ratio": fwd[1] / fwd[0], "value_and_grad_ratio": grad[1] / grad[0]}
    batched = [jax.jit(jax.vmap(lambda p, t=t: t.cost(theta, p))) for t in (full, compacted)]
    b = interleaved_medians(batched, (test_phis,), max(3, repeats // 5))
    out[f"vmapped_{batch}_test_samples"] = {"seconds": b, "ratio": b[1] / b[0]}
    out["max_abs_cost_difference"] = float(jnp.max(jnp.abs(batched[0](test_phis) - batched[1](test_phis))))
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=25)
    parser.add_argument("--batch", type=int, default=100)
    args = parser.parse_args()
    from bench_vision import write_results
    from pipeline.runtime import configure_jax

    configure_jax()
    load = os.getloadavg()
    results = {}
    for name in TASKS:
        r = results[name] = compare(name, args.repeats, args.batch)
        print(f"{name}: full -> compacted  forward "
              + ", ".join(f"{r[c]['forward_s'][0] * 1e3:.2f} -> {r[c]['forward_s'][1] * 1e3:.2f} ms"
                          f" ({r[c]['forward_ratio']:.2f}x)" for c in ("bench_vision_phi", "test_sample_0"))
              + "; value_and_grad "
              + ", ".join(f"{r[c]['value_and_grad_s'][0] * 1e3:.2f} -> {r[c]['value_and_grad_s'][1] * 1e3:.2f} ms"
                          f" ({r[c]['value_and_grad_ratio']:.2f}x)" for c in ("bench_vision_phi", "test_sample_0"))
              + f"; {args.batch} vmapped {r[f'vmapped_{args.batch}_test_samples']['ratio']:.2f}x"
              + f"; max |J diff| {r['max_abs_cost_difference']:.1e}", flush=True)
    write_results(OUT, {"benchmark": "compacted_march_vs_full",
                        "statistic": f"median of {args.repeats}, interleaved",
                        "measured_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                        "load_average_at_start": load, "results": results})
    return 0


if __name__ == "__main__":
    sys.exit(main())
