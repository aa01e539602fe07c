"""What a run shows while it starts and runs: a start-up line whose clock ticks through the
compiles, then the round display; off a terminal, whole lines however long."""

from __future__ import annotations

import io
import re
import time

from rich.console import Console

from pipeline.progress import RoundDisplay, print_summary, startup_display, terminal_console
import pipeline.progress as progress

ROUND = {"tau": 0.5, "repair/acceptance_rate": 0.61, "predict/acceptance_rate": 0.42,
         "test/failure_rate": 0.125, "test/mean_cost": 1.2345, "test/p99_cost": 3.4567,
         "predicted/failure_rate": 0.9}


def _summary(run_dir: str) -> dict:
    stats = {"failure_rate": 0.1, "failure_rate_ci": [0.05, 0.15], "mean_cost": 1.0,
             "p99_cost": 2.0, "max_cost": 3.0}
    return {"task": "power57", "method": "r1", "seed": 0, "run_id": "20260101-000000-abcdef",
            "initial": stats, "repaired": stats, "repair_verdict": {"verdict": "unclear"},
            "failure_set": {"failures": 3, "size": 10, "mean_pairwise_distance": 1.5},
            "failure_level": 4.0, "wall_time_seconds": 12.0, "run_dir": run_dir}


def test_off_a_terminal_a_round_line_is_not_wrapped_at_80_columns():
    out = io.StringIO()
    console = terminal_console(out)
    assert not console.is_terminal and console.width == 80
    with RoundDisplay(50, "power57/r1", console=console) as display:
        display.round_done(1, ROUND)
    lines = out.getvalue().splitlines()  # no bar off a terminal: its last frame would be cut
    assert len(lines) == 1 and lines[0].startswith("round 1:") and len(lines[0]) > 80, lines
    assert lines[0].endswith("predicted FR 90.0%")


def test_off_a_terminal_the_summary_lines_are_whole():
    out = io.StringIO()
    run_dir = "/a/long/project/folder/runs/power57/20260101-000000-abcdef" + "/x" * 20
    print_summary(Console(file=out), _summary(run_dir))  # any console, not only terminal_console's
    assert any(line.endswith(run_dir) and line.startswith("wall time") for line in
               out.getvalue().splitlines()), out.getvalue()


def test_the_summary_says_what_acceptance_an_adapted_step_reached_and_flags_a_miss():
    def printed(reached):
        out = io.StringIO()
        steps = {"repair": {"mode": "auto", "step_size": 6e-14, "target_acceptance": 0.57,
                            "acceptance_after_warmup": reached, "preconditioner": "block"},
                 "predict": {"mode": "fixed", "step_size": 0.01, "target_acceptance": None,
                             "acceptance_after_warmup": 0.9, "preconditioner": "none"}}
        print_summary(Console(file=out, width=300), {**_summary("/runs/x"), "step_sizes": steps})
        return out.getvalue()

    missed = printed(0.23)
    assert ("repair 6e-14 (adapted toward acceptance 0.57, 0.23 after warm-up, preconditioner block)"
            in missed)
    assert "predict 0.01 (fixed, acceptance 0.90, preconditioner none)" in missed
    assert "note: repair's acceptance after warm-up (0.23) is far from its target 0.57" in missed
    assert "note:" not in printed(0.50)  # within 0.2 of the target


def test_the_summary_says_how_far_the_repair_moved_a_trained_policy_against_the_prior():
    from types import SimpleNamespace

    import numpy as np

    from pipeline.outputs import policy_distance

    theta0 = np.array([3.0, 4.0])  # ||theta0|| = 5
    moved = policy_distance(SimpleNamespace(theta_center=theta0), np.array([3.0, 4.2]))
    assert abs(moved["relative_to_theta0"] - 0.04) < 1e-9
    assert policy_distance(SimpleNamespace(theta_center=None), theta0) is None  # power, search, ...

    def printed(kind):
        out = io.StringIO()
        summary = {**_summary("/runs/x"), "policy_distance": moved,
                   "config": {"theta_prior": {"kind": kind, "relative_scale": 0.05}}}
        print_summary(Console(file=out, width=300), summary)
        return out.getvalue()

    assert ("policy moved 4.0% of ||theta0|| from the trained policy; a draw from the Gaussian prior "
            "is 5.0% away") in printed("auto")
    assert "policy moved 4.0% of ||theta0|| from the trained policy\n" in printed("task")


def test_off_a_terminal_the_start_up_is_one_plain_line():
    out = io.StringIO()
    with startup_display(terminal_console(out), "power57/r1"):
        pass
    assert out.getvalue() == "power57/r1: setting up: XLA compiles the kernels...\n"


def test_the_start_up_clock_ticks_and_the_round_display_replaces_it():
    """The compiles happen before the first round (executor.set_populations); the clock the
    start-up line shows must move while they run, not sit at 0:00:00."""
    out = io.StringIO()
    console = Console(file=out, force_terminal=True, width=120)
    with startup_display(console, "power57/r1"):
        time.sleep(1.6)  # a compile, as far as the display can tell
        clocks = set(re.findall(r"\d:\d\d:\d\d", out.getvalue()))
        assert {"0:00:00", "0:00:01"} <= clocks, out.getvalue()
        shown = progress._STARTUP[id(console)]
        with RoundDisplay(50, "power57/r1", console=console):
            assert id(console) not in progress._STARTUP and not shown.live.is_started
    assert "round 1..." in out.getvalue()


def test_no_start_up_line_when_progress_is_off():
    out = io.StringIO()
    with startup_display(terminal_console(out), "power57/r1", enabled=False):
        pass
    assert out.getvalue() == ""


def test_a_run_on_its_own_local_ray_is_told_when_local_measured_faster(tmp_path):
    import json

    from pipeline.executor import single_machine_advice

    bench = tmp_path / "benchmarks" / "results" / "executors_power57.json"
    bench.parent.mkdir(parents=True)
    medians = {"local": {"wall_s_warm": 20.0}, "ray_auto": {"wall_s_warm": 40.0}}
    bench.write_text(json.dumps({"medians": medians}))
    line = single_machine_advice("ray", {"local_ray": 1.0}, bench)
    assert "executor=local took 0.50x ray's wall time" in line and "benchmarks/results/" in line
    assert single_machine_advice("ray", {"local_ray": 0.0}, bench) is None  # a cluster's run
    assert single_machine_advice("local", {}, bench) is None
    medians["local"]["wall_s_warm"] = 41.0
    bench.write_text(json.dumps({"medians": medians}))
    assert single_machine_advice("ray", {"local_ray": 1.0}, bench) is None  # ray no slower: nothing to say
