"""The study's two figures as PNG files: the method comparison and the convergence curves.

Comparison: per task, test failure rate (log), normalised mean and p99 cost, mean +- std over
seeds with every seed as a dot; gradient-free and gradient-based methods split by a dashed line.
Convergence: per task, the normalised p99 test cost per round, mean over seeds per method.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pipeline.study_report import (GRADIENT_FREE, METHOD_LABELS, METHOD_ORDER, ZERO_FAILURE_RATE,
                                   task_normaliser)

COLOURS = {"l2c": "#8c564b", "r0": "#ff7f0e", "gd_r": "#7f7f7f", "gd_a": "#1f77b4", "r1": "#d62728"}


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def comparison_figure(cells: list[dict], tasks, path: Path) -> Path:
    plt = _pyplot()
    metrics = (("failure_rate", "test failure rate", True),
               ("mean_cost_normalised", "mean cost (normalised)", False),
               ("p99_cost_normalised", "p99 cost (normalised)", False))
    fig, axes = plt.subplots(len(metrics), len(tasks), figsize=(2.6 * len(tasks), 7.5),
                             squeeze=False)
    for col, task in enumerate(tasks):
        rows = [c for c in cells if c["task"] == task]
        methods = [m for m in METHOD_ORDER if any(r["method"] == m for r in rows)]
        for row_index, (key, label, log) in enumerate(metrics):
            ax = axes[row_index][col]
            for x, method in enumerate(methods):
                values = np.array([r[key] for r in rows if r["method"] == method], float)
                if log:
                    values = np.maximum(values, ZERO_FAILURE_RATE)
                ax.scatter(np.full(len(values), x) + np.linspace(-0.12, 0.12, len(values)), values,
                           s=10, alpha=0.45, color=COLOURS[method], linewidths=0)
                ax.errorbar(x, values.mean(), yerr=values.std(ddof=1) if len(values) > 1 else 0,
                            fmt="o", color=COLOURS[method], capsize=3, markersize=6)
            split = sum(m in GRADIENT_FREE for m in methods) - 0.5
            ax.axvline(split, color="grey", linestyle="--", linewidth=1)
            ax.set_xticks(range(len(methods)), [METHOD_LABELS[m] for m in methods], fontsize=8)
            if log:
                ax.set_yscale("log")
            if row_index == 0:
                ax.set_title(task)
            if col == 0:
                ax.set_ylabel(label)
            ax.grid(alpha=0.3, axis="y")
    fig.suptitle("Test-set metrics; mean ± std over seeds, dots = seeds\n"
                 "left of the dashed line: gradient-free, right: gradient-based", fontsize=9)
    fig.tight_layout()
    return _save(fig, path)


def convergence_figure(cells: list[dict], tasks, path: Path) -> Path:
    plt = _pyplot()
    fig, axes = plt.subplots(1, len(tasks), figsize=(2.9 * len(tasks), 3.0), squeeze=False)
    for ax, task in zip(axes[0], tasks):
        rows = [c for c in cells if c["task"] == task and c["p99_history"]]
        if not rows:
            continue
        norm = task_normaliser([c for c in cells if c["task"] == task])  # the table's scale
        for method in (m for m in METHOD_ORDER if any(r["method"] == m for r in rows)):
            curves = [dict(r["p99_history"]) for r in rows if r["method"] == method]
            steps = sorted(set.intersection(*(set(c) for c in curves)))
            y = norm(np.array([[c[s] for s in steps] for c in curves]))
            mean = y.mean(0)
            ax.plot(steps, mean, color=COLOURS[method], label=METHOD_LABELS[method], linewidth=1.5)
            if len(curves) > 1:
                sd = y.std(0, ddof=1)
                ax.fill_between(steps, mean - sd, mean + sd, color=COLOURS[method], alpha=0.12)
        ax.set_title(task)
        ax.set_xlabel("round")
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("p99 test cost (normalised)")
    axes[0][-1].legend(fontsize=7)
    fig.tight_layout()
    return _save(fig, path)


def _save(fig, path: Path) -> Path:
    from hardware_export.atomic import atomic_path

    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    _pyplot().close(fig)
    return path
