"""The study's report, built from the runs in MLflow: comparison and convergence figures, tables.

Reads every cell of every sweep of a study back from MLflow (final test metrics, the per-round
test p99, the failure set artifact), normalises costs per task as the paper does (Sec. VI-D),
measures rollout times with and without reverse-mode AD, and writes the figures, CSV tables and
a generated report.md into the output folder (docs/results/ by default).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.runtime import project_dir
from pipeline.sweep import mean_pm_std

METHOD_ORDER = ("l2c", "r0", "gd_r", "gd_a", "r1")  # gradient-free | gradient-based (paper)
GRADIENT_FREE = ("l2c", "r0")
METHOD_LABELS = {"l2c": "L2C", "r0": "R0", "gd_r": "GD_r", "gd_a": "GD_a", "r1": "R1", "theta0": "θ0"}
RUNTIME_TASKS = ("power14", "power57", "formation5", "formation10", "search3v5", "search6v10",
                 "search12v20")
# The paper's runtime table (s, mean over 100 trials; Threadripper 3990X, non-vision tasks).
PAPER_RUNTIME = {"power14": (0.00122, 0.00165), "power57": (0.0107, 0.0136),
                 "formation5": (0.0326, 0.0543), "formation10": (0.628, 0.714),
                 "search3v5": (0.00147, 0.00358), "search12v20": (0.00461, 0.0107)}
FINAL_METRICS = {"failure_rate": "final/repaired/failure_rate",
                 "mean_cost": "final/repaired/mean_cost", "p99_cost": "final/repaired/p99_cost"}
INITIAL_METRICS = {"failure_rate": "final/initial/failure_rate",
                   "mean_cost": "final/initial/mean_cost", "p99_cost": "final/initial/p99_cost"}
THETA0 = "theta0"  # the table's row of the initial policy (the same for every method of a seed)
VISION_TASKS = ("highway", "highway_car", "intersection", "drone_static", "drone_dynamic",
                "grasp_box", "grasp_mug")
V4_TASKS = ("highway", "intersection", "drone_static")  # where the paper's R1 beats theta0
CONVERGENCE_METRIC = "test/p99_cost"
ZERO_FAILURE_RATE = 1e-3  # plotted in place of 0 on the log axis (the paper's plots do the same)


def normaliser(values_max: float, values_min: float):
    """(v - m) / (M - m) with M the max and m = min - 0.1 |min| (the paper's Sec. VI-D)."""
    m = values_min - 0.1 * abs(values_min)
    span = max(values_max - m, 1e-12)
    return lambda v: (np.asarray(v, float) - m) / span


def task_normaliser(rows: list[dict]):
    """The normaliser of one task's table (Sec. VI-D): M = the largest final p99 cost of any of its
    runs, m from the smallest final mean cost. The convergence figure uses it too, so both read
    on one scale (its round-0 points may lie above 1)."""
    return normaliser(max(r["p99_cost"] for r in rows), min(r["mean_cost"] for r in rows))


def collect_cells(study: dict, client) -> list[dict[str, Any]]:
    """One row per (task, method, seed): final metrics, p99 history and failure set, from MLflow."""
    import os

    import mlflow

    from hardware_export.parquet import read_failure_set

    os.environ.setdefault("MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR", "false")

    rows = []
    for task, sweep in study["sweeps"].items():
        experiment = client.get_experiment_by_name(f"radium-{task}")
        runs = client.search_runs([experiment.experiment_id],
                                  f"tags.`radium.sweep_id` = '{sweep['sweep_id']}'",
                                  max_results=1000)
        cells = [r for r in runs if "method" in r.data.tags]
        if not cells:
            raise RuntimeError(f"study {study['study_id']}: no MLflow runs for sweep "
                               f"{sweep['sweep_id']} ({task})")
        for run in cells:
            missing = [k for k in FINAL_METRICS.values() if k not in run.data.metrics]
            if missing:
                raise RuntimeError(f"MLflow run {run.info.run_id} ({task} {run.data.tags['method']}) "
                                   f"lacks {', '.join(missing)}: the cell did not finish")
            history = client.get_metric_history(run.info.run_id, CONVERGENCE_METRIC)
            path = mlflow.artifacts.download_artifacts(run_id=run.info.run_id,
                                                       artifact_path="failures.parquet",
                                                       tracking_uri=study["tracking_uri"])
            failures, _ = read_failure_set(path)
            rows.append({
                "task": task, "method": run.data.tags["method"], "seed": int(run.data.tags["seed"]),
                "mlflow_run_id": run.info.run_id,
                "test_set_size": int(run.data.params["evaluation.test_set_size"]),
                **{k: run.data.metrics[v] for k, v in FINAL_METRICS.items()},
                **{f"initial_{k}": run.data.metrics[v] for k, v in INITIAL_METRICS.items()
                   if v in run.data.metrics},
                "p99_history": sorted((m.step, m.value) for m in history),
                "failure_phis": failures["phi"], "failure_costs": failures["cost"]})
    return rows


def failure_diversity(task, phis: np.ndarray, costs: np.ndarray, reference: dict) -> dict:
    """Spread of a final failure population in prior-standardised phi space.

    spread: mean pairwise distance / that of prior samples (1 = as spread as the prior);
    modes: clusters among the members that fail (J > J*), average linkage cut at half the
    prior's median pairwise distance (0 when none fails)."""
    from scipy.cluster.hierarchy import fcluster, linkage
    from scipy.spatial.distance import pdist

    z = (np.asarray(phis, float) - reference["mean"]) / reference["std"]
    spread = float(pdist(z).mean() / reference["mean_distance"]) if len(z) > 1 else 0.0
    failing = z[np.asarray(costs) > task.failure_level]
    if len(failing) == 0:
        modes = 0
    elif len(failing) == 1:
        modes = 1
    else:
        tree = linkage(failing, method="average")
        modes = int(fcluster(tree, t=0.5 * reference["median_distance"], criterion="distance").max())
    return {"failure_spread": spread, "failure_modes": modes, "failing_members": int(len(failing))}


def prior_reference(task, samples: int = 1000) -> dict:
    """Per-coordinate mean/std of prior phis and their mean/median pairwise distance (standardised)."""
    import jax
    from scipy.spatial.distance import pdist

    phis = np.asarray(task.sample_phi(jax.random.PRNGKey(12345), samples), float)
    mean, std = phis.mean(0), phis.std(0)
    varies = std > 1e-6 * std.max()  # coordinates the prior fixes (e.g. start points) are left out
    mean, std = np.where(varies, mean, 0.0), np.where(varies, std, np.inf)
    d = pdist((phis - mean) / std)
    return {"mean": mean, "std": std, "mean_distance": float(d.mean()),
            "median_distance": float(np.median(d))}


def summarise(cells: list[dict], tasks, methods) -> list[dict]:
    """Per (task, method): mean and std over seeds of the metrics, normalised costs, diversity."""
    from envs import make_task

    table = []
    for task_name in tasks:
        rows = [c for c in cells if c["task"] == task_name]
        if not rows:
            continue
        task = make_task(task_name)
        reference = prior_reference(task)
        norm = task_normaliser(rows)
        for r in rows:
            r["mean_cost_normalised"] = float(norm(r["mean_cost"]))
            r["p99_cost_normalised"] = float(norm(r["p99_cost"]))
            r.update(failure_diversity(task, r["failure_phis"], r["failure_costs"], reference))
        for method in methods:
            mine = [r for r in rows if r["method"] == method]
            if not mine:
                continue
            out: dict[str, Any] = {"task": task_name, "method": method, "seeds": len(mine)}
            for key in ("failure_rate", "mean_cost", "p99_cost", "mean_cost_normalised",
                        "p99_cost_normalised", "failure_spread", "failure_modes", "failing_members"):
                values = np.array([r[key] for r in mine], float)
                out[f"{key}_mean"] = float(values.mean())
                # one seed has no spread: NaN ("n/a" in the tables), not 0
                out[f"{key}_std"] = float(values.std(ddof=1)) if len(values) > 1 else float("nan")
            table.append(out)
        theta0 = theta0_row(task_name, rows)
        if theta0 is not None:
            table.append(theta0)
    return table


def theta0_row(task_name: str, rows: list[dict]) -> dict | None:
    """The initial policy's row: its test metrics per seed (every method of a seed starts from
    the same theta0 and test set), mean and std over seeds."""
    per_seed = {}
    for r in rows:
        if "initial_failure_rate" in r:
            per_seed.setdefault(r["seed"], r)
    if not per_seed:
        return None
    out: dict[str, Any] = {"task": task_name, "method": THETA0, "seeds": len(per_seed)}
    for key in ("failure_rate", "mean_cost", "p99_cost"):
        values = np.array([r[f"initial_{key}"] for r in per_seed.values()], float)
        out[f"{key}_mean"] = float(values.mean())
        out[f"{key}_std"] = float(values.std(ddof=1)) if len(values) > 1 else float("nan")
    return out


def paired_differences(cells: list[dict], task: str, left: str, right: str) -> list[float]:
    """Per seed, failure rate of `left` minus that of `right` (theta0: the initial policy's)."""
    def rates(method):
        if method == THETA0:
            return {c["seed"]: c["initial_failure_rate"] for c in cells
                    if c["task"] == task and "initial_failure_rate" in c}
        return {c["seed"]: c["failure_rate"] for c in cells if c["task"] == task and c["method"] == method}

    a, b = rates(left), rates(right)
    return [float(a[s] - b[s]) for s in sorted(set(a) & set(b))]


def sampling_noise(left: float, right: float, test_set_size: int, seeds: int) -> float:
    """Half-width of a 95 % interval of a difference of two mean failure rates, each averaged over
    `seeds` test sets of `test_set_size` samples: a smaller difference is a tie."""
    variance = (left * (1 - left) + right * (1 - right)) / (test_set_size * seeds)
    return float(1.96 * np.sqrt(variance))


def vision_orderings(cells: list[dict]) -> list[dict]:
    """The paper's vision claims per task, each with the paired per-seed differences:
    V1 R1 and R0 fail less than theta0; V2 R1 has the lowest failure rate of the five methods;
    V3 GD_a is no better than L2C; V4 R1 fails less than theta0 (highway, intersection,
    drone_static). A claim holds or fails on the means over seeds, and is a tie where the two
    means differ by less than the test sets' sampling noise (`sampling_noise`)."""
    out = []
    for task in dict.fromkeys(c["task"] for c in cells if c["task"] in VISION_TASKS):
        mine = [c for c in cells if c["task"] == task]
        mean = {m: float(np.mean([c["failure_rate"] for c in mine if c["method"] == m]))
                for m in dict.fromkeys(c["method"] for c in mine)}
        initial = [c["initial_failure_rate"] for c in mine if "initial_failure_rate" in c]
        if initial:
            mean[THETA0] = float(np.mean(initial))
        test_set_size = min(c["test_set_size"] for c in mine)

        def claim(name, left, right, left_lower=True):
            """The claim that `left` fails less than `right` (more, with left_lower=False)."""
            diffs = paired_differences(cells, task, left, right)
            noise = sampling_noise(mean[left], mean[right], test_set_size, max(len(diffs), 1))
            gap = (mean[right] - mean[left]) * (1 if left_lower else -1)
            out.append({"task": task, "claim": name, "left": mean[left], "right": mean[right],
                        "verdict": "tie" if abs(gap) <= noise else "holds" if gap > 0 else "fails",
                        "noise": noise, "paired_differences": " ".join(f"{d:+.3f}" for d in diffs)})

        for m in ("r1", "r0"):
            if m in mean and THETA0 in mean:
                claim(f"V1: {METHOD_LABELS[m]} < theta0", m, THETA0)
        others = [m for m in METHOD_ORDER if m in mean and m != "r1"]
        if "r1" in mean and others:
            best_other = min(others, key=lambda m: mean[m])
            claim(f"V2: R1 best (vs {METHOD_LABELS[best_other]})", "r1", best_other)
        if "gd_a" in mean and "l2c" in mean:
            claim("V3: GD_a no better than L2C", "gd_a", "l2c", left_lower=False)
        if task in V4_TASKS and "r1" in mean and THETA0 in mean:
            claim("V4: R1 < theta0", "r1", THETA0)
    return out


def orderings(table: list[dict]) -> list[dict]:
    """The paper's claims per task: R1 <= GD_a and R1 <= GD_r, R0 <= L2C (mean test failure rate);
    'tie' says the two means are equal (power57's R0 and L2C both fail everywhere), which the
    counts of orderings that hold should not take as support."""
    out = []
    for task in dict.fromkeys(r["task"] for r in table):
        fr = {r["method"]: r["failure_rate_mean"] for r in table if r["task"] == task}
        for better, worse in (("r1", "gd_a"), ("r1", "gd_r"), ("r0", "l2c")):
            if better in fr and worse in fr:
                out.append({"task": task, "claim": f"{METHOD_LABELS[better]} <= {METHOD_LABELS[worse]}",
                            "left": fr[better], "right": fr[worse],
                            "holds": bool(fr[better] <= fr[worse]),
                            "tie": bool(fr[better] == fr[worse])})
    return out


def measure_runtimes(tasks=RUNTIME_TASKS, trials: int = 100) -> list[dict]:
    """The runtime table on this machine, next to the paper's figures."""
    from envs import make_task
    from pipeline.rollout_timing import time_rollouts

    rows = []
    for name in tasks:
        timing = time_rollouts(make_task(name), trials=trials)
        paper = PAPER_RUNTIME.get(name, (None, None))
        rows.append({"task": name, "trials": trials,
                     "forward_mean_s": timing["forward"][0], "forward_std_s": timing["forward"][1],
                     "forward_median_s": timing["forward"][2],
                     "with_ad_mean_s": timing["with_ad"][0], "with_ad_std_s": timing["with_ad"][1],
                     "with_ad_median_s": timing["with_ad"][2],
                     "ad_over_forward": timing["with_ad"][2] / timing["forward"][2],
                     "compile_seconds": timing["compile_seconds"],
                     "paper_forward_s": paper[0], "paper_with_ad_s": paper[1]})
    return rows


def _cell_row(c: dict) -> dict:
    keep = ("task", "method", "seed", "mlflow_run_id", "failure_rate", "mean_cost", "p99_cost",
            "mean_cost_normalised", "p99_cost_normalised", "failure_spread", "failure_modes",
            "failing_members")
    return {k: c[k] for k in keep if k in c}


def write_report(folder: Path, out_dir: Path | None = None, tracker=None, console=None,
                 runtime_trials: int = 100, runtime_tasks=RUNTIME_TASKS) -> Path:
    """Build docs/results/ (figures, CSV tables) and docs/results.md from study `folder`."""
    import pandas as pd

    from hardware_export.atomic import atomic_path, write_json
    from pipeline.study_figures import comparison_figure, convergence_figure
    from pipeline.tracking import open_client

    folder = Path(folder)
    study = json.loads((folder / "study.json").read_text())
    out_dir = Path(out_dir) if out_dir else project_dir() / "docs" / "results"
    plan = study["plan"]
    tasks = [t for t in plan["tasks"] if t in study["sweeps"]]
    client = open_client(study["tracking_uri"])
    cells = collect_cells(study, client)
    table = summarise(cells, tasks, plan["methods"])
    claims = orderings([r for r in table if r["method"] != THETA0])
    vision_claims = vision_orderings(cells)
    runtimes = measure_runtimes(runtime_tasks, trials=runtime_trials) if runtime_trials else []
    out_dir.mkdir(parents=True, exist_ok=True)
    figures = [comparison_figure(cells, tasks, out_dir / "comparison.png"),
               convergence_figure(cells, tasks, out_dir / "convergence.png")]
    for name, rows in (("results.csv", table), ("cells.csv", [_cell_row(c) for c in cells]),
                       ("orderings.csv", claims), ("runtime.csv", runtimes),
                       *((("vision_orderings.csv", vision_claims),) if vision_claims else ())):
        with atomic_path(out_dir / name) as tmp:
            pd.DataFrame(rows).to_csv(tmp, index=False)
    write_json(out_dir / "study.json", {k: v for k, v in study.items()})
    markdown = render_markdown(study, table, claims, runtimes, out_dir, vision_claims)
    with atomic_path(out_dir / "report.md") as tmp:
        tmp.write_text(markdown)
    if tracker is not None:
        tracker.log_metrics({f"{r['task']}/{r['method']}/{k}": r[k] for r in table
                             for k in ("failure_rate_mean", "mean_cost_mean", "p99_cost_mean")})
        tracker.log_artifacts(out_dir)
    if console is not None:
        console.print(f"report: {out_dir / 'report.md'} ({', '.join(f.name for f in figures)})")
    return out_dir


def _pm(row: dict, key: str, digits: int = 3) -> str:
    """mean ± std of `key`, or n/a where the row has no such figure (theta0's diversity)."""
    if f"{key}_mean" not in row:
        return "n/a"
    return mean_pm_std(row, key, digits)


def render_markdown(study: dict, table, claims, runtimes, out_dir: Path, vision_claims=()) -> str:
    plan, machine = study["plan"], study.get("machine", {})
    rel = "."
    lines = [
        "# Results: the comparison study",
        "",
        "Generated by `pipeline/study_report.py` from the runs in MLflow; do not edit by hand.",
        "",
        f"- Made with: `make study PROFILE={plan['profile']}` (study `{study['study_id']}`, "
        f"MLflow experiment `radium-study`, run `{study.get('mlflow_run_id')}`); "
        f"regenerate this page with `make study-report STUDY={study['study_id']}`.",
        f"- Machine: {machine.get('cpu', '?')}, {machine.get('cores', '?')} cores, "
        f"{machine.get('memory_gib', '?')} GiB, Python {machine.get('python', '?')}.",
        f"- Wall time of the whole study: **{study.get('wall_time_seconds', float('nan')):.0f} s** "
        + "(" + ", ".join(f"{t} {s['wall_time_seconds']:.0f} s" for t, s in study["sweeps"].items())
        + ").",
        f"- Methods {', '.join(plan['methods'])}; seeds {', '.join(map(str, plan['seeds']))}; "
        "test set: `evaluation.test_set_size` prior samples per run (1000 unless the budget "
        "overrides it); equal sample budgets across the methods of a task.",
        "",
        "Budgets (overrides of `conf/<task>.yaml`, profile `" + plan["profile"] + "`):",
        "",
        "| task | overrides |",
        "|---|---|",
        *[f"| {t} | {' '.join(plan['overrides'].get(t, [])) or 'none (conf as is)'} |"
          for t in plan["tasks"]],
        "",
        "## Comparison",
        "",
        f"![comparison]({rel}/comparison.png)",
        "",
        "Costs are normalised per task as (v − m)/(M − m), M = the largest p99 test cost of any "
        "run, m = the smallest mean test cost − 10 % of its magnitude (Sec. VI-D). A failure rate "
        f"of 0 is drawn at {ZERO_FAILURE_RATE:g}.",
        "",
        "## Convergence",
        "",
        f"![convergence]({rel}/convergence.png)",
        "",
        "## Table (mean ± std over seeds)",
        "",
        "Failure spread: mean pairwise distance of the final failure population in "
        "prior-standardised φ space, divided by that of prior samples (1 = as spread as the "
        "prior). Modes: clusters among the members that fail (J > J*), average linkage cut at "
        "half the prior's median pairwise distance. Failing: members with J > J* (of the population).",
        "",
        "| task | method | failure rate | mean cost | p99 cost | mean (norm.) | p99 (norm.) "
        "| failure spread | modes | failing |",
        "|---|---|---|---|---|---|---|---|---|---|",
        *[f"| {r['task']} | {METHOD_LABELS.get(r['method'], r['method'])} | {_pm(r, 'failure_rate')} "
          f"| {_pm(r, 'mean_cost')} | {_pm(r, 'p99_cost')} | {_pm(r, 'mean_cost_normalised')} "
          f"| {_pm(r, 'p99_cost_normalised')} | {_pm(r, 'failure_spread', 2)} "
          f"| {_pm(r, 'failure_modes', 1)} | {_pm(r, 'failing_members', 1)} |" for r in table],
        "",
        "## The paper's orderings (mean test failure rate)",
        "",
        "| task | claim | left | right | holds |",
        "|---|---|---|---|---|",
        *[f"| {c['task']} | {c['claim']} | {c['left']:.3f} | {c['right']:.3f} | "
          f"{'tie' if c.get('tie') else 'yes' if c['holds'] else '**no**'} |" for c in claims],
        "",
    ]
    if vision_claims:
        lines += [
            "## The paper's vision orderings (mean test failure rate, paired per-seed differences)",
            "",
            "A claim whose two means differ by less than `noise` (the half-width of a 95 % interval of "
            "their difference over the seeds' test sets) is a tie.",
            "",
            "| task | claim | left | right | noise | verdict | left − right per seed |",
            "|---|---|---|---|---|---|---|",
            *[f"| {c['task']} | {c['claim']} | {c['left']:.3f} | {c['right']:.3f} | {c['noise']:.3f} "
              f"| {c['verdict']} | {c['paired_differences']} |" for c in vision_claims],
            "",
        ]
    if runtimes:
        lines += [
            "## Rollout time, with and without reverse-mode AD",
            "",
            f"One rollout J(θ, φ) (with AD: J and its gradient w.r.t. θ and φ), jitted, "
            f"{runtimes[0]['trials']} prior samples, on this machine, next to the paper's "
            "(Threadripper 3990X, mean of 100).",
            "",
            "| task | forward (s) | with AD (s) | median AD / median forward | paper forward (s) | paper with AD (s) |",
            "|---|---|---|---|---|---|",
            *[f"| {r['task']} | {r['forward_mean_s']:.2e} ± {r['forward_std_s']:.1e} "
              f"| {r['with_ad_mean_s']:.2e} ± {r['with_ad_std_s']:.1e} | {r['ad_over_forward']:.2f} "
              f"| {'' if r['paper_forward_s'] is None else r['paper_forward_s']} "
              f"| {'' if r['paper_with_ad_s'] is None else r['paper_with_ad_s']} |" for r in runtimes],
            "",
        ]
    return "\n".join(lines)
