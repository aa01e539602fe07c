"""A search3v5 bundle's main.py in the current Robotarium simulator: its start-up and its verdict.

Why: the current simulator (robotarium_python_simulator 2.x, not the PyPI package the tests use)
drives the robots to main.py's initial poses before main.py runs, and rejects an experiment whose
poses it cannot reach; this records, per scenario and seekers choice, with main.py's default
arguments (figure, real time) and headless (--no-figure), how long that start-up took and what
the simulator said at the end of the script.
Run: python benchmarks/bench_robotarium_startup.py BUNDLE --simulator DIR [--revision REV]
where DIR holds a checkout of github.com/robotarium/robotarium_python_simulator (its `rps`
package is put first on PYTHONPATH of each run; nothing of it is kept here). Each run is a
subprocess of this script in `--one` mode, which times the Robotarium's constructor (the
start-up) and then runs main.py's own main().
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import random
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from host_info import host_cpu

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "docs" / "results" / "robotarium_startup.json"
MODES = {"default": [], "no_figure": ["--no-figure"]}
VERDICTS = {  # the first words of each end-of-script verdict the current simulator prints
    "No errors or warnings": "no errors or warnings",
    "No hard errors detected": "no hard errors (actuator-limit warnings)",
    "Errors detected": "errors: will not run on the Robotarium",
}
TIMEOUT_S = 900       # per run; a start-up that never ends is recorded as unfinished


def run_one(bundle: Path, seekers: str, scenario: int, mode: str, seed: int, out_dir: Path) -> None:
    """In this process (the current `rps` first on sys.path): main.py with its Robotarium's
    constructor timed; prints one JSON line with the start-up's iterations and wall seconds."""
    random.seed(seed)               # the simulator's charger draw
    import numpy as np
    np.random.seed(seed)            # its deadlock-escape waypoints and sensor noise
    spec = importlib.util.spec_from_file_location("bundle_main", bundle / "main.py")
    main = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(main)
    startup = {}
    base = main.robotarium.Robotarium

    class TimedRobotarium(base):
        def __init__(self, **kwargs):
            began = time.perf_counter()
            super().__init__(**kwargs)
            startup.update(iterations=int(self._iteration), wall_s=time.perf_counter() - began,
                           time_step_s=float(self.TIME_STEP))

    main.robotarium = type(main.robotarium)("timed_robotarium")
    main.robotarium.Robotarium = TimedRobotarium
    began = time.perf_counter()
    code = main.main(["--seekers", seekers, "--scenario", str(scenario), "--out-dir",
                      str(out_dir)] + MODES[mode])
    print("STARTUP " + json.dumps({**startup, "script_wall_s": time.perf_counter() - began,
                                   "exit": code}), flush=True)


def simulator_version(simulator: Path) -> str | None:
    """The VERSION its setup.py declares (its rps/__version__.py is empty)."""
    setup = simulator / "setup.py"
    found = re.search(r"^VERSION\s*=\s*['\"]([^'\"]+)['\"]", setup.read_text(), re.M) \
        if setup.exists() else None
    return found[1] if found else None


def verdict_of(stdout: str) -> str | None:
    """The end-of-script verdict the current simulator printed, in VERDICTS' words."""
    for words, verdict in VERDICTS.items():
        if words in stdout:
            return verdict
    return None


def measure(bundle: Path, simulator: Path, seekers: str, scenario: int, mode: str,
            seed: int) -> dict:
    """One run of main.py in a subprocess with the current simulator; what it reported."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(simulator), str(ROOT / "benchmarks")]),
           "MPLBACKEND": "Agg"}
    with tempfile.TemporaryDirectory() as out:
        command = [sys.executable, __file__, str(bundle), "--one", seekers, str(scenario), mode,
                   str(seed), out]
        began = time.perf_counter()
        try:
            proc = subprocess.run(command, env=env, cwd=out, capture_output=True, text=True,
                                  timeout=TIMEOUT_S)
        except subprocess.TimeoutExpired as err:
            text = err.stdout.decode() if isinstance(err.stdout, bytes) else (err.stdout or "")
            return {"seekers": seekers, "scenario": scenario, "mode": mode, "seed": seed,
                    "finished": False, "wall_s": TIMEOUT_S,
                    "startup_finished": "At initial conditions" in text}
        wall = time.perf_counter() - began
    line = next((ln for ln in proc.stdout.splitlines() if ln.startswith("STARTUP ")), None)
    row = {"seekers": seekers, "scenario": scenario, "mode": mode, "seed": seed,
           "finished": proc.returncode == 0 and line is not None, "wall_s": wall,
           "returncode": proc.returncode}
    if line is None:
        row["stderr_tail"] = proc.stderr[-2000:]
        return row
    startup = json.loads(line[len("STARTUP "):])
    row.update(startup_iterations=startup["iterations"],
               startup_simulated_s=startup["iterations"] * startup["time_step_s"],
               startup_wall_s=startup["wall_s"], script_wall_s=startup["script_wall_s"],
               verdict=verdict_of(proc.stdout),
               verdict_lines=[ln.strip() for ln in proc.stdout.splitlines()
                              if ln.strip() and any(w in ln for w in
                                                    ("errors", "Errors", "WARNING", "exceed",
                                                     "too close", "outside"))])
    return row


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("bundle", type=Path, help="bundles/search3v5/<run_id>")
    parser.add_argument("--simulator", type=Path, help="checkout of the current simulator")
    parser.add_argument("--revision", help="its git commit, recorded with the results")
    parser.add_argument("--modes", default=",".join(MODES), help="default,no_figure")
    parser.add_argument("--out", type=Path, default=OUT)
    parser.add_argument("--one", nargs=5, metavar=("SEEKERS", "SCENARIO", "MODE", "SEED", "OUT"),
                        help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.one:
        seekers, scenario, mode, seed, out = args.one
        run_one(args.bundle, seekers, int(scenario), mode, int(seed), Path(out))
        return 0
    if args.simulator is None or not (args.simulator / "rps" / "robotarium.py").exists():
        print(f"error: --simulator: {args.simulator} holds no rps/robotarium.py", file=sys.stderr)
        return 2
    config = json.loads((args.bundle / "robotarium.json").read_text())
    modes = args.modes.split(",")
    unknown = sorted(set(modes) - set(MODES))
    if unknown:
        print(f"error: --modes: {unknown} not in {sorted(MODES)}", file=sys.stderr)
        return 2
    rows = []
    for seekers in config["seekers_choices"]:
        for scenario in range(config["scenarios"]):
            for mode in modes:
                seed = scenario + 100 * config["seekers_choices"].index(seekers)
                row = measure(args.bundle, args.simulator, seekers, scenario, mode, seed)
                rows.append(row)
                print(json.dumps(row), flush=True)
    result = {"benchmark": "bench_robotarium_startup", "host_cpu": host_cpu(),
              "simulator": {"repository": "github.com/robotarium/robotarium_python_simulator",
                            "revision": args.revision, "version": simulator_version(args.simulator)},
              "bundle": {"task": config["task"], "run_id": config["run_id"],
                         "scenarios": config["scenarios"],
                         "start_separation_m": config["start"]["separation_m"],
                         "lead_in_iterations": config["start"]["lead_in_iterations"],
                         "game_iterations": config["time"]["iterations"]},
              "timeout_s": TIMEOUT_S, "runs": rows}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
