"""The bad-input battery: how `python -m pipeline experiment` answers bad input, kills and damage.

Every case is a fresh CLI process (power57, a small config, executor=local unless the case says)
under $RADIUM_PROJECT_DIR. Kills are timed by polling the run folder's checkpoint, and a resumed
or disturbed run is compared with an undisturbed run of the same config and seed: summary.json's
initial, repaired and failure_set numbers and every rounds.csv column but time/* must be equal.
Usage: .venv/bin/python benchmarks/bad_input_battery.py [--project-dir /tmp/battery-project]
       [--out docs/results/bad_input_battery.json] [--only case,case]
Results: the JSON file --out names, one record per case (command, exit code, first error line,
equal_to_undisturbed, notes).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import psutil

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from pipeline.checkpoint import CheckpointError, load_checkpoint  # noqa: E402

TASK = "power57"
SMALL = ["rounds=3", "steps_per_round=3", "chains=4", "quench_rounds=1",
         "evaluation.test_set_size=64", "output.export_bundle=false"]
# round 10 must exist for the kill "at round 10"
LONG = ["rounds=12", "steps_per_round=3", "chains=4", "quench_rounds=1",
        "evaluation.test_set_size=64", "output.export_bundle=false"]
# a run that lasts past 30 s on 2 cores (LONG, and even 100 rounds, end before that once the
# kernels are in the JAX cache: the undisturbed runs' times are in the log)
LONGER = ["rounds=400", *LONG[1:]]
# a Ray run long enough that an actor can be killed between its first and its last round
RAY_RUN = ["rounds=6", "steps_per_round=3", "chains=4", "quench_rounds=1",
           "evaluation.test_set_size=64", "output.export_bundle=false"]


class Battery:
    """The cases' shared state: the project folder, the records so far, the undisturbed runs."""

    def __init__(self, project_dir: Path):
        self.project_dir = project_dir
        self.records: list[dict[str, Any]] = []
        self.references: dict[str, Path] = {}

    # ---- processes ------------------------------------------------------------------------

    def env(self, project_dir: Path | None = None) -> dict[str, str]:
        env = dict(os.environ, PYTHONPATH=str(ROOT),
                   RADIUM_PROJECT_DIR=str(project_dir or self.project_dir))
        env.pop("RAY_ADDRESS", None)  # a case's Ray is its own local one
        return env

    def command(self, *args: str) -> list[str]:
        return [sys.executable, "-m", "pipeline", "experiment", *args, "--no-progress"]

    def run(self, args: list[str], project_dir: Path | None = None,
            timeout: float = 900) -> dict[str, Any]:
        """Run one command to its end: exit code, stdout, stderr."""
        start = time.perf_counter()
        proc = subprocess.run(args, cwd=ROOT, env=self.env(project_dir), capture_output=True,
                              text=True, timeout=timeout)
        return {"returncode": proc.returncode, "stdout": proc.stdout, "stderr": proc.stderr,
                "seconds": round(time.perf_counter() - start, 1)}

    def start(self, args: list[str], project_dir: Path | None = None) -> subprocess.Popen:
        return subprocess.Popen(args, cwd=ROOT, env=self.env(project_dir), stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True, start_new_session=True)

    def runs_dir(self, project_dir: Path | None = None) -> Path:
        return (project_dir or self.project_dir) / "runs" / TASK

    def run_folders(self, project_dir: Path | None = None) -> set[str]:
        folder = self.runs_dir(project_dir)
        return {p.name for p in folder.iterdir() if p.is_dir()} if folder.is_dir() else set()

    def new_run(self, before: set[str], project_dir: Path | None = None) -> Path | None:
        """The run folder created since `before` (None: none yet)."""
        new = sorted(self.run_folders(project_dir) - before)
        return self.runs_dir(project_dir) / new[-1] if new else None

    @staticmethod
    def checkpoint_round(run_dir: Path | None) -> int | None:
        """The round the run's checkpoint holds (None: no readable checkpoint yet)."""
        if run_dir is None:
            return None
        try:
            checkpoint = load_checkpoint(run_dir)
        except CheckpointError:
            return None
        return None if checkpoint.extra.get("before_round_0") else checkpoint.round_index

    @staticmethod
    def kill_tree(proc: subprocess.Popen) -> list[int]:
        """kill -9 the driver alone, the way a crash or the OOM killer ends it; its leftover
        children are then ended by id so that they hold no cores for the next case."""
        try:
            children = psutil.Process(proc.pid).children(recursive=True)
        except psutil.NoSuchProcess:
            children = []
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
        left = [c.pid for c in children if c.is_running()]
        time.sleep(2)
        for child in children:
            try:
                if child.is_running():
                    child.kill()
            except psutil.NoSuchProcess:
                pass
        return left

    # ---- records --------------------------------------------------------------------------

    @staticmethod
    def shown(command: list[str]) -> str:
        """`command` as a user would type it (python for this interpreter)."""
        return " ".join("python" if a == sys.executable else a for a in command)

    @staticmethod
    def first_error(text: str) -> str | None:
        for line in text.splitlines():
            if "error:" in line.lower() or line.startswith("Traceback"):
                return line.strip()
        return None

    def record(self, case: str, command: list[str] | str, result: dict[str, Any] | None,
               equal: bool | None, notes: str, **extra) -> dict[str, Any]:
        shown = command if isinstance(command, str) else self.shown(command)
        stderr = result["stderr"] if result else ""
        entry = {"case": case, "command": shown,
                 "exit_code": result["returncode"] if result else None,
                 "first_error_line": self.first_error(stderr) if result else None,
                 # a Python exception's own line comes last, after its traceback
                 "last_stderr_line": (stderr.strip().splitlines() or [None])[-1] if result else None,
                 "traceback": "Traceback (most recent call last)" in stderr,
                 "equal_to_undisturbed": equal, "notes": notes, **extra}
        if result and result["returncode"] not in (0, 2):
            entry["stderr_tail"] = stderr[-1500:]
        self.records.append(entry)
        print(json.dumps(entry, indent=1), flush=True)
        return entry

    # ---- comparisons ----------------------------------------------------------------------

    @staticmethod
    def _numbers(value: Any) -> Any:
        """`value` with its text fields dropped (failure_set's meaning), for comparison."""
        if isinstance(value, dict):
            return {k: Battery._numbers(v) for k, v in value.items() if not isinstance(v, str)}
        if isinstance(value, list):
            return [Battery._numbers(v) for v in value]
        return value

    @staticmethod
    def compare(run_dir: Path, reference: Path, ignore: tuple[str, ...] = ()) -> tuple[bool, str]:
        """(equal, what differs) of two finished runs' results."""
        diffs = []
        a = json.loads((run_dir / "summary.json").read_text())
        b = json.loads((reference / "summary.json").read_text())
        for key in ("initial", "repaired", "failure_set"):
            if Battery._numbers(a[key]) != Battery._numbers(b[key]):
                diffs.append(f"summary.json {key}: {Battery._numbers(a[key])} != {Battery._numbers(b[key])}")
        ra, rb = pd.read_csv(run_dir / "rounds.csv"), pd.read_csv(reference / "rounds.csv")
        columns = [c for c in rb.columns if not c.startswith("time/") and c not in ignore]
        if list(ra.columns) != list(rb.columns):
            diffs.append(f"rounds.csv columns differ: {sorted(set(ra.columns) ^ set(rb.columns))}")
        elif len(ra) != len(rb):
            diffs.append(f"rounds.csv has {len(ra)} rows, the undisturbed run {len(rb)}")
        else:
            for column in columns:
                x, y = ra[column].to_numpy(), rb[column].to_numpy()
                same = (x == y) | (pd.isna(x) & pd.isna(y))
                if not same.all():
                    row = int(np.argmin(same))
                    diffs.append(f"rounds.csv {column} differs first in row {row}: {x[row]!r} != {y[row]!r}")
        return not diffs, "; ".join(diffs)

    @staticmethod
    def mlflow_state(project_dir: Path, run_dir: Path) -> dict[str, Any]:
        """The MLflow run of a finished run folder: its status and resume tags."""
        from mlflow.tracking import MlflowClient

        summary = json.loads((run_dir / "summary.json").read_text())
        client = MlflowClient(tracking_uri=f"sqlite:///{project_dir / 'mlflow.db'}")
        run = client.get_run(summary["mlflow"]["run_id"])
        return {"mlflow_status": run.info.status,
                "previous_session": run.data.tags.get("radium.previous_session"),
                "resumed_from_round": run.data.tags.get("resumed_from_round"),
                "run_name": run.info.run_name}

    # ---- cases ----------------------------------------------------------------------------

    def reference(self, name: str, overrides: list[str], executor: str = "local") -> Path:
        """An undisturbed finished run of `overrides` (seed 0), run once."""
        if name not in self.references:
            before = self.run_folders()
            args = self.command(TASK, "--executor", executor, "--seed", "0", *overrides)
            result = self.run(args)
            run_dir = self.new_run(before)
            if result["returncode"] != 0 or run_dir is None:
                raise SystemExit(f"undisturbed run {name} failed ({result['returncode']}): "
                                 f"{result['stderr'][-2000:]}")
            print(f"undisturbed {name}: {run_dir} in {result['seconds']} s", flush=True)
            self.references[name] = run_dir
        return self.references[name]

    def bad_input(self) -> None:
        # the bad argument goes last, so that no small-config override replaces it
        cases = [("unknown task", TASK.replace("57", "99"), []),
                 ("unknown method", TASK, ["--method", "sgd"]),
                 ("unknown key", TASK, ["roundz=5"]),
                 ("bad value chains=0", TASK, ["chains=0"]),
                 ("bad value repair.step_size=fast", TASK, ["repair.step_size=fast"]),
                 ("bad value repair.preconditioner=diag", TASK, ["repair.preconditioner=diag"])]
        for case, task, bad in cases:
            before = self.run_folders()
            command = self.command(task, "--executor", "local", *SMALL, *bad)
            result = self.run(command, timeout=300)
            written = sorted(self.run_folders() - before)
            self.record(case, command, result, None,
                        f"run folders written: {written or 'none'}; took {result['seconds']} s")

    def resume_missing(self) -> None:
        command = self.command(TASK, "--resume", "20000101-000000-000000")
        result = self.run(command, timeout=300)
        self.record("resume of a missing run id", command, result, None,
                    f"took {result['seconds']} s")

    def kill_and_resume(self, label: str, seconds: float | None = None,
                        at_round: int | None = None, overrides: list[str] = LONG) -> None:
        reference = self.reference(" ".join(overrides[:1]), overrides)
        before = self.run_folders()
        command = self.command(TASK, "--executor", "local", "--seed", "0", *overrides)
        proc, start = self.start(command), time.perf_counter()
        run_dir, killed_round = None, None
        while proc.poll() is None:
            run_dir = run_dir or self.new_run(before)
            reached = self.checkpoint_round(run_dir)
            elapsed = time.perf_counter() - start
            if (seconds is not None and elapsed >= seconds) or (
                    at_round is not None and reached is not None and reached >= at_round):
                break
            time.sleep(0.05 if at_round is not None else 0.2)
        if proc.poll() is not None:
            self.record(label, command, None, None,
                        f"the run ended by itself (exit {proc.returncode}) before the kill")
            return
        run_dir = run_dir or self.new_run(before)
        elapsed = round(time.perf_counter() - start, 1)
        leftover = self.kill_tree(proc)
        killed_round = self.checkpoint_round(run_dir)
        state = ("no run folder" if run_dir is None else
                 "checkpoint before round 0" if killed_round is None else
                 f"checkpoint of round {killed_round}")
        notes = f"kill -9 of the driver at {elapsed} s ({state}); children left by the kill: {len(leftover)}"
        if run_dir is None:
            self.record(label, "kill -9 <driver>; no run id to resume", None, None,
                        notes + "; nothing was written, so there is nothing to resume (start again)")
            return
        resume = self.command(TASK, "--resume", run_dir.name)
        result = self.run(resume)
        equal, diffs, extra = None, "", {}
        if result["returncode"] == 0:
            equal, diffs = self.compare(run_dir, reference)
            extra = self.mlflow_state(self.project_dir, run_dir)
            notes += (f"; resumed in {result['seconds']} s: MLflow status {extra['mlflow_status']}, "
                      f"radium.previous_session={extra['previous_session']}, "
                      f"resumed_from_round={extra['resumed_from_round']}")
        if diffs:
            notes += f"; differs: {diffs}"
        self.record(label, resume, result, equal, notes, killed_at_seconds=elapsed,
                    killed_checkpoint_round=killed_round, run_id=run_dir.name, **extra)

    def corrupt_checkpoint(self) -> None:
        before = self.run_folders()
        command = self.command(TASK, "--executor", "local", "--seed", "0", *LONG)
        proc = self.start(command)
        run_dir = None
        while proc.poll() is None and self.checkpoint_round(run_dir) is None:
            run_dir = run_dir or self.new_run(before)
            time.sleep(0.2)
        self.kill_tree(proc)
        path = run_dir / "checkpoint.npz"
        path.write_bytes(np.random.default_rng(0).bytes(path.stat().st_size))
        resume = self.command(TASK, "--resume", run_dir.name)
        result = self.run(resume, timeout=300)
        named = bool(result["stderr"]) and str(path) in (self.first_error(result["stderr"]) or "")
        self.record("corrupt checkpoint", resume, result, None,
                    f"{path} overwritten with {path.stat().st_size} random bytes after the run "
                    f"was killed; the error line names the file: {named}")

    def truncated_bundle(self) -> None:
        before = self.run_folders()
        overrides = [o for o in SMALL if not o.startswith("output.export_bundle")]
        result = self.run(self.command(TASK, "--executor", "local", "--seed", "0", *overrides))
        run_dir = self.new_run(before)
        bundle = self.project_dir / "bundles" / TASK / run_dir.name
        if result["returncode"] != 0 or not bundle.is_dir():
            self.record("truncated bundle", "experiment with its bundle", result, None,
                        f"the run meant to write the bundle failed; no {bundle}")
            return
        target = bundle / "policy.parquet"
        size = target.stat().st_size
        with open(target, "r+b") as f:
            f.truncate(size // 2)
        code = f"from hardware_export import load_bundle; load_bundle({str(bundle)!r})"
        loaded = self.run([sys.executable, "-c", code], timeout=300)
        self.record("truncated bundle: load_bundle", f"python -c \"{code}\"", loaded, None,
                    f"{target} truncated from {size} to {size // 2} bytes; the error names the "
                    f"file: {str(target) in loaded['stderr']}")
        command = self.command(TASK, "--executor", "local", "--method", "predict",
                               f"policy.from_bundle={bundle}", *SMALL)
        predict = self.run(command, timeout=300)
        self.record("truncated bundle: --method predict policy.from_bundle", command, predict, None,
                    f"the error names the file: {str(target) in predict['stderr']}")

    def two_at_once(self) -> None:
        fresh = self.project_dir.with_name(self.project_dir.name + "-two-at-once")
        shutil.rmtree(fresh, ignore_errors=True)
        fresh.mkdir(parents=True)
        commands = [self.command(TASK, "--executor", "local", "--seed", str(seed), *SMALL)
                    for seed in (0, 1)]
        start = time.perf_counter()
        procs = [self.start(c, project_dir=fresh) for c in commands]
        outs = [p.communicate(timeout=1800) for p in procs]
        seconds = round(time.perf_counter() - start, 1)
        codes = [p.returncode for p in procs]
        from mlflow.tracking import MlflowClient

        client = MlflowClient(tracking_uri=f"sqlite:///{fresh / 'mlflow.db'}")
        experiment = client.get_experiment_by_name(f"radium-{TASK}")
        runs = client.search_runs([experiment.experiment_id]) if experiment else []
        statuses = sorted(f"{r.info.run_name}: {r.info.status}" for r in runs)
        folders = sorted(self.run_folders(fresh))
        finished = [f for f in folders if (self.runs_dir(fresh) / f / "summary.json").exists()]
        both = codes == [0, 0] and len(finished) == 2 and sum("FINISHED" in s for s in statuses) == 2
        result = {"returncode": max(codes, key=abs), "stderr": outs[0][1] + outs[1][1]}
        self.record("two runs at once on a fresh store",
                    " & ".join(self.shown(c) for c in commands), result, None,
            f"exit codes {codes} in {seconds} s (fresh {fresh}); run folders with a summary: "
            f"{len(finished)}; MLflow runs: {statuses}; experiment kind tag: "
            f"{experiment.tags.get('mlflow.experimentKind') if experiment else None}; both "
            f"finished and logged: {both}", exit_codes=codes)

    def ray_actor_killed(self) -> None:
        reference = self.reference("ray", RAY_RUN, executor="ray")
        before = self.run_folders()
        command = self.command(TASK, "--executor", "ray", "--seed", "0", *RAY_RUN)
        proc = self.start(command)
        run_dir, victim = None, None
        while proc.poll() is None:
            run_dir = run_dir or self.new_run(before)
            reached = self.checkpoint_round(run_dir)
            if reached is not None and reached >= 1:  # mid-run: round 1 done, more to come
                actors = [p for p in psutil.Process(proc.pid).children(recursive=True)
                          if "ChainActor" in " ".join(p.cmdline() or [])]
                if actors:
                    victim = actors[0]
                    victim_round = reached
                    victim.kill()
                    break
            time.sleep(0.1)
        out, err = proc.communicate(timeout=1800)
        result = {"returncode": proc.returncode, "stderr": err}
        if victim is None:
            self.record("Ray actor killed mid-run", command, result, None,
                        "no ChainActor was found among the driver's processes before the run ended")
            return
        equal, diffs = (self.compare(run_dir, reference, ignore=("faults/actor_restarts",))
                        if proc.returncode == 0 else (None, ""))
        restarts = None
        if proc.returncode == 0:
            restarts = float(pd.read_csv(run_dir / "rounds.csv")["faults/actor_restarts"].iloc[-1])
        notes = (f"kill -9 of ChainActor pid {victim.pid} after round {victim_round} was "
                 f"checkpointed; final faults/actor_restarts = {restarts}")
        if diffs:
            notes += f"; differs: {diffs}"
        self.record("Ray actor killed mid-run", command, result, equal, notes,
                    actor_restarts=restarts, run_id=run_dir.name)


CASES = {"bad_input": Battery.bad_input, "resume_missing": Battery.resume_missing,
         "kill_5s": lambda b: b.kill_and_resume("kill -9 of the driver at 5 s, then --resume", seconds=5),
         "kill_30s": lambda b: b.kill_and_resume("kill -9 of the driver at 30 s, then --resume",
                                                 seconds=30, overrides=LONGER),
         "kill_round10": lambda b: b.kill_and_resume("kill -9 of the driver at round 10, then --resume",
                                                     at_round=10),
         "corrupt_checkpoint": Battery.corrupt_checkpoint,
         "truncated_bundle": Battery.truncated_bundle, "two_at_once": Battery.two_at_once,
         "ray_actor_killed": Battery.ray_actor_killed}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--project-dir", default="/tmp/battery-project")
    parser.add_argument("--out", default=str(ROOT / "docs" / "results" / "bad_input_battery.json"))
    parser.add_argument("--only", help=f"comma-separated cases of {', '.join(CASES)}")
    args = parser.parse_args()
    names = args.only.split(",") if args.only else list(CASES)
    unknown = [n for n in names if n not in CASES]
    if unknown:
        parser.error(f"unknown cases {unknown}; known: {', '.join(CASES)}")
    project_dir = Path(args.project_dir).resolve()
    project_dir.mkdir(parents=True, exist_ok=True)
    battery = Battery(project_dir)
    start = time.perf_counter()
    for name in names:
        CASES[name](battery)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"task": TASK, "small_config": SMALL, "kill_config": LONG,
                               "kill_30s_config": LONGER,
                               "ray_config": RAY_RUN, "cases": battery.records,
                               "battery_seconds": round(time.perf_counter() - start)},
                              indent=1, default=lambda v: None if isinstance(v, float) and math.isnan(v) else str(v)) + "\n")
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
