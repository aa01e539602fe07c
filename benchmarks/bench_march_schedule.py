"""The mug's march schedule (three compactions, converged rays stop) against one compaction.

Why: envs/grasp/scene.MARCH_SCHEDULE gives the mug compactions after 8, 16 and 40 steps (512,
128 and 64 rays at a time) and stops rays whose last step was below 1e-5 m; the box keeps one
compaction after 16 steps (256 at a time). This measures both schedules on both objects side by
side (bench_march_union.compare_renders: one process, single-threaded on one core, interleaved
calls, medians; the render, J, value_and_grad, a chain actor's repair grid, the evaluator's
batch) and how far the depth images are apart on 100 of the experiments' test samples.
Run: .venv/bin/python benchmarks/bench_march_schedule.py [--tasks a,b]  ->  benchmarks/results/march_schedule.json
"""

from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
OUT = ROOT / "benchmarks" / "results" / "march_schedule.json"


def measure(task_name: str, repeats: int) -> dict:
    import envs.grasp.scene as gs
    from bench_march_union import compare_renders
    from envs.grasp.task import KINDS

    kind = KINDS[task_name]
    configs = {"one_compaction": gs.render_config(kind, **gs.MARCH_SCHEDULE["box"], march_restages=(),
                                                  march_min_step=0.0),
               "staged": gs.render_config(kind, **gs.MARCH_SCHEDULE["mug"])}
    return {**compare_renders(task_name, configs, repeats),
            "shipped": "staged" if gs.MARCH_SCHEDULE[kind] == gs.MARCH_SCHEDULE["mug"] else "one_compaction"}


def describe(r: dict) -> str:
    from bench_march_union import describe_renders

    return describe_renders(r, "one_compaction", "staged")


def main() -> int:
    from bench_vision import run_pinned_task_benchmark

    return run_pinned_task_benchmark(__file__, __doc__, OUT, "march_schedule_staged_vs_one_compaction",
                                     measure, describe, tasks="grasp_box,grasp_mug", repeats=40)


if __name__ == "__main__":
    sys.exit(main())
