"""The grasp rollout with the U-Net encoders' weight gradients as patches^T g and as (g^T patches)^T.

Why: `envs.policies.nets.UNET_ENCODER_WEIGHT_GRAD` picks how the encoders' reverse passes form dw
(conv2d's `weight_grad`). XLA:CPU runs patches^T g as one dot over both arrays' first axis, slower
than the product written the other way round and kept so by an optimization barrier. Side by side
in one process (same theta0 and phi, interleaved calls, medians), single-threaded on one core as a
throughput worker or chain actor, in both compile orders: one rollout, the samplers' and the
evaluator's batches, and J and its gradients to round-off.
Run: .venv/bin/python benchmarks/bench_weight_grad.py  ->  benchmarks/results/weight_grad.json
"""

from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
OUT = ROOT / "benchmarks" / "results" / "weight_grad.json"


def measure(task_name: str, repeats: int) -> dict:
    from bench_unet_impls import compare_before_and_now

    before, now = {"unet_encoder_weight_grad": "patches_t_g"}, {"unet_encoder_weight_grad": "g_t_patches"}
    return {"now_compiled_first": compare_before_and_now(task_name, repeats, before, now, now_first=True),
            "before_compiled_first": compare_before_and_now(task_name, repeats, before, now),
            "variants": {"before": before, "now": now}}


def describe(r: dict) -> str:
    from bench_unet_impls import describe as describe_one

    return "; ".join(f"{order}: {describe_one(r[order])}"
                     for order in ("before_compiled_first", "now_compiled_first"))


def main() -> int:
    from bench_vision import run_pinned_task_benchmark

    return run_pinned_task_benchmark(__file__, __doc__, OUT, "unet_encoder_weight_grad", measure,
                                     describe, tasks="grasp_box,grasp_mug", repeats=30)


if __name__ == "__main__":
    sys.exit(main())
