"""Does repair work out of the box? Runs `make experiment` for tasks x profiles x seeds, one after
another, and keeps one row per finished run in a CSV (theta0's and the repaired policy's test
failure rates with their intervals, the verdict, wall time, the adapted step sizes and how far
the repaired policy moved from a trained theta0).

    python benchmarks/repair_verdicts.py --tasks grasp_box,grasp_mug --seeds 0,1,2 \
        --profiles default,paper --out docs/results/repair_verdicts.csv

Rows already in the CSV are skipped and a run interrupted mid-way resumes from its last checkpoint
(an unfinished run folder with the same config), so the same command continues the table; a
profile is a conf/study.yaml profile ("default": the task's conf as it is); `--args` adds
overrides to every run (a budget cut, listed in the CSV's `overrides` column).

    python benchmarks/repair_verdicts.py --report docs/results/repair_verdicts.csv

prints the table of the runs without overrides: per task and seed, theta0's failure rate, the
repair at the default settings (its wall time and adapted step sizes) and, beside it, at `paper`;
with `--into docs/tuning.md` it replaces the table between that page's `verdicts` markers instead.
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

FIELDS = ("task", "profile", "method", "seed", "executor", "overrides", "initial_failure_rate",
          "initial_ci_low", "initial_ci_high", "repaired_failure_rate", "repaired_ci_low",
          "repaired_ci_high", "verdict", "initial_mean_cost", "repaired_mean_cost",
          "repair_step_size", "predict_step_size", "repair_acceptance_after_warmup",
          "predict_acceptance_after_warmup", "warmup_rounds", "predicted_failures", "chains",
          "wall_seconds", "run_dir", "repaired_distance")


def row_key(row) -> tuple:
    return (row["task"], row["profile"], row["method"], str(row["seed"]), row["overrides"])


def read_rows(path: Path) -> list[dict]:
    if not path.exists():
        return []
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def add_row(path: Path, row: dict) -> None:
    """Add `row` to the CSV as it is on disk now (another table's runs may have added rows since
    this one started), replacing a row with the same key."""
    rows = [r for r in read_rows(path) if row_key(r) != row_key(row)]
    write_rows(path, [*rows, row])


def write_rows(path: Path, rows: list[dict]) -> None:
    """Rewrite the whole CSV through a temporary sibling, so a kill never leaves half a row."""
    from hardware_export.atomic import atomic_path

    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        with open(tmp, "w", newline="") as f:
            writer = csv.DictWriter(f, FIELDS)
            writer.writeheader()
            writer.writerows(rows)


def after_warmup(history: list[dict], key: str, warmup: int) -> float:
    """Mean of a per-round figure over the rounds after warm-up (all rounds if none are)."""
    values = [row[key] for row in history if key in row and row["round"] > warmup]
    values = values or [row[key] for row in history if key in row]
    return sum(values) / len(values) if values else float("nan")


def run_one(task: str, profile: str, method: str, seed: int, executor: str, extra: list[str],
            runs_dir: str) -> dict:
    from pipeline.config import load_config
    from pipeline.coordinator import resume_experiment, run_experiment
    from pipeline.study import profile_overrides

    overrides = [*profile_overrides(profile).get(task, ()), *extra, f"method={method}",
                 f"seed={seed}", f"executor={executor}", "tracking.enabled=false",
                 "output.export_bundle=false", "output.views=false", "output.progress=false",
                 f"output.runs_dir={runs_dir}"]
    config = load_config(task, overrides)
    interrupted = unfinished_run(Path(runs_dir) / task, config.to_dict())
    if interrupted is None:
        result = run_experiment(config)
    else:
        print(f"{task} {profile} {method} seed {seed}: resuming {interrupted}", flush=True)
        result = resume_experiment(interrupted, [f"output.runs_dir={runs_dir}"], task=task)
    s = result.summary
    import pandas as pd

    history = pd.read_csv(result.run_dir / "rounds.csv").to_dict("records")
    steps = s.get("step_sizes", {})
    warmup = max((v.get("warmup_rounds", 0) for v in steps.values()), default=0)
    return {
        "task": task, "profile": profile, "method": method, "seed": seed, "executor": executor,
        "overrides": " ".join(extra),
        "initial_failure_rate": s["initial"]["failure_rate"],
        "initial_ci_low": s["initial"]["failure_rate_ci"][0],
        "initial_ci_high": s["initial"]["failure_rate_ci"][1],
        "repaired_failure_rate": s["repaired"]["failure_rate"],
        "repaired_ci_low": s["repaired"]["failure_rate_ci"][0],
        "repaired_ci_high": s["repaired"]["failure_rate_ci"][1],
        "verdict": s["repair_verdict"]["verdict"],
        "initial_mean_cost": s["initial"]["mean_cost"], "repaired_mean_cost": s["repaired"]["mean_cost"],
        "repair_step_size": steps.get("repair", {}).get("step_size"),
        "predict_step_size": steps.get("predict", {}).get("step_size"),
        "repair_acceptance_after_warmup": after_warmup(history, "repair/acceptance_rate", warmup),
        "predict_acceptance_after_warmup": after_warmup(history, "predict/acceptance_rate", warmup),
        "warmup_rounds": warmup, "predicted_failures": s["failure_set"]["failures"],
        "chains": config.chains, "wall_seconds": round(s["wall_time_seconds"], 1),
        "run_dir": str(result.run_dir),
        "repaired_distance": (s.get("policy_distance") or {}).get("relative_to_theta0", ""),
    }


def unfinished_run(task_runs: Path, plan: dict) -> str | None:
    """The id of a run under `task_runs` that was stopped before it finished and has this config."""
    from pipeline.checkpoint import CheckpointError, RunRecord

    for run_dir in sorted(task_runs.glob("*/")):
        try:
            record = RunRecord.load(run_dir)
        except CheckpointError:
            continue
        if record.header.status != "finished" and record.header.plan == plan:
            return record.checkpoint.run_id
    return None


def percent_ci(row: dict, which: str) -> str:
    """'14.5 % [12.4, 16.8]' from a row's `<which>_failure_rate` and its interval."""
    rate, low, high = (100 * float(row[f"{which}_{k}"]) for k in ("failure_rate", "ci_low", "ci_high"))
    return f"{rate:.1f} % [{low:.1f}, {high:.1f}]"


def report(rows: list[dict]) -> str:
    """Markdown table of the runs without overrides, one line per task and seed, with the
    default profile's repair beside the paper profile's (a dash where that run is missing)."""
    plain = {(r["task"], r["seed"], r["profile"]): r for r in rows if r["overrides"] == "" and r["method"] == "r1"}
    lines = ["| task | seed | theta0 | default: repaired | verdict | wall s | repair step | predict step "
             "| moved | paper: repaired | verdict |", "|" + " --- |" * 11]
    for task, seed in sorted({(t, s) for t, s, _ in plain}, key=lambda k: (k[0], int(k[1]))):
        default, paper = plain.get((task, seed, "default")), plain.get((task, seed, "paper"))
        first = default or paper
        cells = [task, seed, percent_ci(first, "initial")]
        if default:
            cells += [percent_ci(default, "repaired"), default["verdict"], f"{float(default['wall_seconds']):.0f}",
                      f"{float(default['repair_step_size']):.2g}", f"{float(default['predict_step_size']):.2g}",
                      f"{100 * float(default['repaired_distance']):.1f} %" if default.get("repaired_distance") else "-"]
        else:
            cells += ["-"] * 6
        cells += [percent_ci(paper, "repaired"), paper["verdict"]] if paper else ["-", "-"]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


BEGIN, END = "<!-- verdicts:begin -->", "<!-- verdicts:end -->"


def put_table(page: Path, table: str) -> None:
    """Replace what lies between the BEGIN and END markers of `page` with `table`."""
    text = page.read_text()
    if text.count(BEGIN) != 1 or text.count(END) != 1 or text.index(BEGIN) > text.index(END):
        raise SystemExit(f"error: {page} must hold one {BEGIN} line followed by one {END} line")
    head, rest = text.split(BEGIN)
    page.write_text(f"{head}{BEGIN}\n{table}\n{END}{rest.split(END, 1)[1]}")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--report", metavar="CSV", help="print the table of this CSV and run nothing")
    parser.add_argument("--into", metavar="PAGE", help="with --report: write the table between PAGE's verdicts markers")
    parser.add_argument("--tasks", help="comma-separated tasks")
    parser.add_argument("--profiles", default="default", help="comma-separated profiles (default, paper)")
    parser.add_argument("--methods", default="r1")
    parser.add_argument("--seeds", default="0")
    parser.add_argument("--executor", default="local")
    parser.add_argument("--args", default="", help="overrides for every run, e.g. 'rounds=3'")
    parser.add_argument("--runs-dir", default=str(ROOT / "runs" / "repair_verdicts"))
    parser.add_argument("--out", default=str(ROOT / "bench-results" / "repair_verdicts.csv"))
    args = parser.parse_args(argv)
    if args.into and not args.report:
        parser.error("--into needs --report CSV")
    if args.report:
        table = report(read_rows(Path(args.report)))
        if args.into:
            put_table(Path(args.into), table)
        else:
            print(table)
        return 0
    if not args.tasks:
        parser.error("--tasks is required (or --report CSV)")
    from pipeline.runtime import configure_jax

    configure_jax()
    out = Path(args.out)
    extra = args.args.split()
    for task in args.tasks.split(","):
        for profile in args.profiles.split(","):
            for method in args.methods.split(","):
                for seed in (int(s) for s in args.seeds.split(",")):
                    key = (task, profile, method, str(seed), " ".join(extra))
                    if key in {row_key(r) for r in read_rows(out)}:
                        continue
                    row = run_one(task, profile, method, seed, args.executor, extra, args.runs_dir)
                    add_row(out, {k: row[k] for k in FIELDS})
                    print(f"{task} {profile} {method} seed {seed}: "
                          f"{100 * row['initial_failure_rate']:.1f}% -> "
                          f"{100 * row['repaired_failure_rate']:.1f}% {row['verdict']} "
                          f"({row['wall_seconds']:.0f} s)", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
