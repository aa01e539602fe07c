"""What the terminal shows: a ticking line while a run starts (Ray, XLA compiles), then one
progress line per round with the figures that matter, then a summary.

Off a terminal (a log file, CI) each phase and round is one line, never hard-wrapped.
"""

from __future__ import annotations

import contextlib
from typing import IO, Any, Iterator, Mapping

from rich.console import Console
from rich.progress import (BarColumn, MofNCompleteColumn, Progress, SpinnerColumn, TextColumn,
                           TimeElapsedColumn)
from rich.table import Table

# the start-up line shown on each console, until that console's round display replaces it
_STARTUP: dict[int, Progress] = {}


def terminal_console(file: IO[str] | None = None) -> Console:
    """The console a command reports on (stderr unless `file`); off a terminal, lines are written
    whole (rich would otherwise wrap them at 80 columns, splitting a round's figures in two)."""
    console = Console(file=file, stderr=file is None)
    console.soft_wrap = not console.is_terminal
    return console


@contextlib.contextmanager
def startup_display(console: Console, title: str, enabled: bool = True,
                    text: str = "setting up: XLA compiles the kernels...") -> Iterator[None]:
    """A live line `<title> ⠋ 0:00:12 <text>` while a run sets up, its clock ticking through the
    compiles; the round display that follows on `console` ends it (RoundDisplay.__enter__).
    Off a terminal it is one plain line."""
    if not enabled:
        yield
        return
    if not console.is_terminal:
        console.print(f"{title}: {text}", highlight=False, soft_wrap=True)
        yield
        return
    progress = Progress(TextColumn("[bold]{task.fields[title]}"), SpinnerColumn(),
                        TimeElapsedColumn(), TextColumn("{task.description}"), console=console,
                        transient=True)
    progress.add_task(text, total=None, title=title)
    progress.start()
    _STARTUP[id(console)] = progress
    try:
        yield
    finally:
        end_startup(console)


def end_startup(console: Console) -> None:
    """Take the start-up line off `console`, if one is shown."""
    progress = _STARTUP.pop(id(console), None)
    if progress is not None:
        progress.stop()


def _pct(x: float | None) -> str:
    return "-" if x is None else f"{100 * x:.1f}%"


class RoundDisplay:
    """A rich progress bar whose description carries the round's key figures."""

    def __init__(self, total_rounds: int, title: str, enabled: bool = True,
                 console: Console | None = None, first_round: int = 1):
        self.console = console or Console(stderr=True)
        self.enabled = enabled
        self._progress = Progress(TextColumn("[bold]{task.fields[title]}"), BarColumn(),
                                  MofNCompleteColumn(), TimeElapsedColumn(),
                                  TextColumn("{task.description}"), console=self.console,
                                  disable=not enabled or not self.console.is_terminal,
                                  transient=False)  # off a terminal: round_done's lines instead
        self._task = self._progress.add_task(f"round {first_round}..." if first_round == 1 else
                                             f"resuming at round {first_round}...",
                                             total=total_rounds, title=title,
                                             completed=first_round - 1)

    def __enter__(self):
        end_startup(self.console)
        self._progress.__enter__()
        return self

    def __exit__(self, *exc):
        self._progress.__exit__(*exc)

    def round_done(self, round_index: int, m: Mapping[str, Any]) -> None:
        text = (f"τ={m['tau']:.2f} acc θ {m.get('repair/acceptance_rate', float('nan')):.2f} "
                f"φ {m.get('predict/acceptance_rate', float('nan')):.2f} | test FR "
                f"{_pct(m.get('test/failure_rate'))} mean {m.get('test/mean_cost', float('nan')):.3f} "
                f"p99 {m.get('test/p99_cost', float('nan')):.3f} | predicted FR "
                f"{_pct(m.get('predicted/failure_rate'))}")
        self._progress.update(self._task, completed=round_index, description=text)
        if not self.console.is_terminal and self.enabled:
            self.console.print(f"round {round_index}: {text}", highlight=False, soft_wrap=True)


def print_summary(console: Console, summary: Mapping[str, Any]) -> None:
    """The one-screen summary at the end of a run (its lines whole off a terminal)."""
    whole = not console.is_terminal
    table = Table(title=f"{summary['task']} · {summary['method']} · seed {summary['seed']} · "
                        f"run {summary['run_id']}")
    table.add_column("test set", justify="left")
    table.add_column("initial policy", justify="right")
    table.add_column("repaired policy", justify="right")
    init, rep = summary["initial"], summary["repaired"]
    ci = lambda m: f"{_pct(m['failure_rate'])} [{_pct(m['failure_rate_ci'][0])}, {_pct(m['failure_rate_ci'][1])}]"
    table.add_row("failure rate [95% CI]", ci(init), ci(rep))
    for key, label in (("mean_cost", "mean cost"), ("p99_cost", "99th pct cost"),
                       ("max_cost", "max cost")):
        table.add_row(label, f"{init[key]:.4f}", f"{rep[key]:.4f}")
    console.print(table)
    verdict = summary.get("repair_verdict")
    if verdict and verdict["verdict"] == "worse":
        console.print("[bold red]warning: the repaired policy fails more often than the initial one "
                      "on the test set (95% intervals disjoint); look at the repair settings "
                      "(repair.step_size, repair.potential_scale) before you deploy it[/]",
                      soft_wrap=whole)
    elif verdict and verdict["verdict"] == "not_run":
        console.print("repair: not run (prediction only: the failures below attack this fixed policy)",
                      soft_wrap=whole)
    elif verdict:
        console.print(f"repair: {verdict['verdict']} (95% intervals of the test failure rate "
                      f"{'disjoint' if verdict['verdict'] == 'better' else 'overlap'})",
                      soft_wrap=whole)
    moved = summary.get("policy_distance")
    if moved and verdict and verdict["verdict"] != "not_run":
        prior = summary["config"]["theta_prior"]
        held = (f"; a draw from the Gaussian prior is {_pct(prior['relative_scale'])} away"
                if prior["kind"] in ("auto", "gaussian") else "")
        console.print(f"policy moved {_pct(moved['relative_to_theta0'])} of ||theta0|| from the trained "
                      f"policy{held}", soft_wrap=whole)
    fs = summary["failure_set"]
    console.print(f"failure search: {fs['failures']} of the {fs['size']} environments sampled to "
                  f"break the final policy make it fail (J > J* = {summary['failure_level']}); "
                  f"mean pairwise distance {fs['mean_pairwise_distance']:.3f}. The failure rate is "
                  f"the test set's, above; the search finds failure modes, it does not count them.",
                  soft_wrap=whole)
    steps = summary.get("step_sizes") or {}
    if steps:
        console.print("step sizes: " + "; ".join(f"{name} {s['step_size']:.3g} ({_step_note(s)})"
                                                 for name, s in steps.items()), soft_wrap=whole)
        for name, s in steps.items():
            if off_target(s):
                console.print(f"note: {name}'s acceptance after warm-up ({s['acceptance_after_warmup']:.2f}) "
                              f"is far from its target {s['target_acceptance']:g}; docs/tuning.md, "
                              "'When a repair does not help', says what that means", soft_wrap=whole)
    if summary.get("executor_advice"):
        console.print(summary["executor_advice"], soft_wrap=whole)
    console.print(f"wall time {summary['wall_time_seconds']:.1f} s · outputs {summary['run_dir']}",
                  soft_wrap=whole)
    if summary.get("mlflow", {}).get("run_id"):
        console.print(f"MLflow run {summary['mlflow']['run_id']} "
                      f"(experiment {summary['mlflow']['experiment']}): make mlflow-ui",
                      soft_wrap=whole)


def _step_note(s: dict) -> str:
    """How a population's step came about: "adapted toward acceptance 0.57, 0.55 after warm-up,
    preconditioner block", or "fixed, acceptance 0.98, ..."."""
    reached = s.get("acceptance_after_warmup")
    if s["mode"] == "auto":
        how = f"adapted toward acceptance {s['target_acceptance']:g}"
        how += " of a MALA proposal (the moves are noise-free)" if s.get("adapted_on") == "mala_proposal" else ""
        how += f", {reached:.2f} after warm-up" if reached is not None else ""
    else:
        how = "fixed" + (f", acceptance {reached:.2f}" if reached is not None else "")
    return f"{how}, preconditioner {s['preconditioner']}"


def off_target(s: dict, tolerance: float = 0.2) -> bool:
    """An adapted step whose acceptance after warm-up missed its target by more than `tolerance`."""
    reached = s.get("acceptance_after_warmup")
    return s["mode"] == "auto" and reached is not None and abs(reached - s["target_acceptance"]) > tolerance

