"""Command line: `python -m pipeline experiment TASK [--method M] [--seed S] [key=value ...]`.

Bad input (unknown task, field, type or value) exits with status 2 and a message naming the
field and what is allowed, before any work starts.
"""

from __future__ import annotations

import argparse
import contextlib
import signal
import sys
import threading

from pipeline.config import (COMPARED_METHODS, EXECUTOR_NAMES, METHOD_NAMES, ConfigError, check_seed,
                             load_config)


def positive_count_argument(text: str) -> int:
    """argparse type of a count that must be >= 1."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {value}")
    return value


def seed_argument(text: str) -> int:
    """argparse type of --seed for pretrain and render: the experiments' rule (check_seed)."""
    try:
        value = int(text)
    except ValueError:
        value = text  # check_seed refuses it with the same message as a bad integer
    try:
        return check_seed(value)
    except ConfigError as err:
        raise argparse.ArgumentTypeError(str(err)) from None


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m pipeline",
                                     description="Predict and repair failures with RADIUM.")
    sub = parser.add_subparsers(dest="command", required=True)
    exp = sub.add_parser("experiment", help="run one experiment (conf/<task>.yaml + overrides)")
    exp.add_argument("task", help="task name, e.g. power57")
    exp.add_argument("overrides", nargs="*", metavar="key=value",
                     help="config overrides, e.g. rounds=5 repair.step_size=1e-5")
    exp.add_argument("--method", choices=METHOD_NAMES, help="r1 (RADIUM, MALA), r0 (RMH), "
                     "gd_a, gd_r, l2c, predict (failures of a fixed policy, no repair); default "
                     "from the config")
    exp.add_argument("--seed", type=int, help="random seed (default from the config)")
    exp.add_argument("--executor", choices=EXECUTOR_NAMES, help="where chains run")
    exp.add_argument("--config", help="a YAML file instead of conf/<task>.yaml")
    exp.add_argument("--profile", help="apply a profile of conf/study.yaml first (paper: the "
                                       "research code's settings; several joined by commas)")
    exp.add_argument("--no-tracking", action="store_true", help="do not log to MLflow")
    exp.add_argument("--no-progress", action="store_true", help="no per-round progress display")
    exp.add_argument("--print-config", action="store_true",
                     help="print the validated config and exit")
    exp.add_argument("--resume", metavar="RUN_ID",
                     help="continue the interrupted run runs/TASK/RUN_ID from its last completed "
                          "round, with its own config (overrides: executor, ray.*, output.progress)")
    sweep = sub.add_parser("sweep", help="the method x seed grid as concurrent Ray tasks, "
                                          "one parent MLflow run with a nested run per cell")
    sweep.add_argument("task", help="task name, e.g. power14")
    sweep.add_argument("overrides", nargs="*", metavar="key=value",
                       help="config overrides applied to every cell")
    sweep.add_argument("--methods", help="comma-separated methods (default: "
                                         f"{','.join(m for m in COMPARED_METHODS)})")
    sweep.add_argument("--seeds", help="comma-separated seeds (default: 0,1,2,3)")
    sweep.add_argument("--address", help="a running Ray cluster (default: $RAY_ADDRESS, else local)")
    sweep.add_argument("--resume", metavar="SWEEP_ID",
                       help="continue the interrupted sweep runs/TASK/SWEEP_ID with its own grid "
                            "and overrides: finished cells are kept, the others continue")
    study = sub.add_parser("study", help="the comparison study of conf/study.yaml: a sweep per "
                                          "task, then figures and tables (docs/results.md)")
    study.add_argument("--profile",
                       help="override profile in conf/study.yaml (default, paper, laptop, smoke; "
                            "several joined by commas, e.g. paper,laptop; default: default, or "
                            "a resumed study's own)")
    study.add_argument("--tasks", help="comma-separated tasks (default: the file's)")
    study.add_argument("--methods", help="comma-separated methods (default: the file's)")
    study.add_argument("--seeds", help="comma-separated seeds (default: the file's)")
    study.add_argument("--address", help="a running Ray cluster (default: $RAY_ADDRESS, else local)")
    study.add_argument("--out", help="report folder (default: docs/results)")
    study.add_argument("--resume", "--continue", dest="study_id", metavar="STUDY_ID",
                       help="continue the interrupted study runs/study/STUDY_ID with its own plan: "
                            "finished task sweeps are kept, the interrupted one resumes "
                            "(--tasks: tasks to add to it)")
    study.add_argument("--no-report", action="store_true", help="run the sweeps, skip the report")
    report = sub.add_parser("study-report", help="rebuild a study's figures and tables from MLflow")
    report.add_argument("study_id", help="a folder name under runs/study/, e.g. study-20261214-...")
    report.add_argument("--out", help="report folder (default: docs/results)")
    report.add_argument("--runtime-trials", type=int, default=100,
                        help="rollouts timed per task for the runtime table (0: skip)")
    export = sub.add_parser("export", help="write the hardware bundle bundles/<task>/<run_id>/ "
                                            "of a finished run (hardware_export.bundle)")
    export.add_argument("run_id", help="a folder name under runs/<task>/")
    export.add_argument("--task", help="the run's task, if the run id exists for several")
    export.add_argument("--runs", help="the runs folder (default: runs/ of the project)")
    export.add_argument("--out", help="the bundles folder (default: bundles/ of the project)")
    pretrain = sub.add_parser("pretrain", help="train a vision task's initial policy theta0 into "
                                                "envs/weights/<task>.npz (envs/<family>/pretrain.py)")
    pretrain.add_argument("task", help="a vision task, e.g. highway")
    pretrain.add_argument("--seed", type=seed_argument, default=0, help="training seed (default 0)")
    pretrain.add_argument("--quick", action="store_true",
                          help="a tiny run (seconds), for checks: needs --out or --check, so that "
                               "the shipped weights stay")
    pretrain.add_argument("--out", help="weights file (default: envs/weights/<task>.npz)")
    pretrain.add_argument("--no-tracking", action="store_true", help="do not log to MLflow")
    pretrain.add_argument("--check", action="store_true",
                          help="train into a temporary file (or --out) and compare its theta with "
                               "the shipped envs/weights/<task>.npz: bit for bit, else both "
                               "policies' failures on the same test scenes; exit 1 when they fail "
                               "at different rates (McNemar p < 0.05)")
    pretrain.add_argument("--check-samples", type=positive_count_argument, default=1000,
                          help="test scenes of --check's comparison (default 1000: the "
                               "experiments' seed-0 test set)")
    render = sub.add_parser("render", help="a PNG of what a vision task's policy sees (theta0, "
                                            "one prior sample of phi)")
    render.add_argument("task", help="a vision task, e.g. highway")
    render.add_argument("--seed", type=seed_argument, default=0,
                        help="seed of the phi sample (default 0)")
    render.add_argument("--out", help="PNG path (default: renders/<task>-seed<seed>.png; "
                                      "`make docs-images` writes docs/images/)")
    render.add_argument("--columns", type=int, default=6, help="frames shown (default 6)")
    return parser


def _pretrain(args) -> int:
    from pathlib import Path

    from envs.registry import UnknownTaskError, pretrainer
    from envs.weights import weights_path
    from pipeline.pretrain import run_pretrain

    try:
        pretrainer(args.task)
    except UnknownTaskError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    if args.quick and not args.out and not args.check:
        print(f"error: --quick trains a throw-away policy for checks; give --out PATH (or --check): "
              f"without either it would replace the shipped {weights_path(args.task)}",
              file=sys.stderr)
        return 2
    check = weights_path(args.task) if args.check else None
    if check is not None and not check.is_file():
        print(f"error: --check: task {args.task!r} ships no weights file ({check})", file=sys.stderr)
        return 2
    info = run_pretrain(args.task, seed=args.seed, quick=args.quick,
                        out=Path(args.out) if args.out else None,
                        tracking=not args.no_tracking, check=check,
                        check_samples=args.check_samples)
    shown = {k: v for k, v in info.items() if not isinstance(v, (list, dict))}
    print("\n".join(f"{k}: {v}" for k, v in sorted(shown.items())))
    if check is None:
        return 0
    result = info["check"]
    print("check: " + ", ".join(f"{k} {v}" for k, v in result.items() if not isinstance(v, dict)))
    entries = f"{result.get('differing_entries', '?')} of {result.get('entries', '?')} entries differ"
    if result["verdict"] == "bitwise":
        print(f"check: reproduced: the trained theta equals {check} ({entries})")
        return 0
    print(f"check: not bit for bit: the trained theta differs from {check} ({entries})")
    scenes = result.get("test_set")
    if scenes is None:  # not comparable entry by entry (another layout): nothing to score
        print(f"check: NOT reproduced: {result.get('reason', 'the files cannot be compared')}")
        return 1
    print(f"check: on the same {scenes['test_samples']} test scenes, on this machine, the retrain "
          f"fails {100 * scenes['trained_failure_rate']:.1f} % and the shipped file "
          f"{100 * scenes['reference_failure_rate_here']:.1f} % (only the retrain fails on "
          f"{scenes['only_trained_fails']}, only the shipped file on "
          f"{scenes['only_reference_fails']}; McNemar exact p = {scenes['mcnemar_p']:.3g})")
    if result["verdict"] == "within sampling error":
        print("check: reproduced within sampling error (not bit for bit: XLA on another CPU or "
              "version rounds differently, and training amplifies it)")
        return 0
    print("check: NOT reproduced: the two policies fail at different rates (p < 0.05)")
    return 1


def _render(args) -> int:
    from pathlib import Path

    from envs.registry import UnknownTaskError
    from pipeline.runtime import configure_jax, project_dir
    from pipeline.views import NotAVisionTaskError, render_task_view

    if args.columns < 1:
        print(f"error: --columns must be at least 1; got {args.columns}", file=sys.stderr)
        return 2
    configure_jax()
    # renders/ is ignored by git: exploring seeds never overwrites the committed docs/images/
    out = (Path(args.out) if args.out else
           project_dir() / "renders" / f"{args.task}-seed{args.seed}.png")
    try:
        view = render_task_view(args.task, out, seed=args.seed, columns=args.columns)
    except (UnknownTaskError, NotAVisionTaskError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(f"{view['path']}: {view['frames']} frames of {view['image_shape'][0]}x"
          f"{view['image_shape'][1]}, cost {view['cost']:.3f}{' (a failure)' if view['failure'] else ''}")
    return 0


def _export(args) -> int:
    from pathlib import Path

    from hardware_export import BundleError, write_bundle
    from pipeline.checkpoint import CheckpointError, find_run_dir
    from pipeline.runtime import project_dir

    try:
        run_dir = find_run_dir(Path(args.runs) if args.runs else project_dir() / "runs",
                               args.run_id, args.task)
        bundle = write_bundle(run_dir, Path(args.out) if args.out else project_dir() / "bundles")
    except (CheckpointError, BundleError) as err:
        print(f"error: {str(err).removeprefix('resume: ')}", file=sys.stderr)
        return 2
    print(f"bundle {bundle}")
    return 0


def _study(args) -> int:
    from pathlib import Path

    from pipeline.study import run_study, study_dir

    out = Path(args.out) if args.out else None
    if args.command == "study-report":
        from pipeline.study_report import write_report

        if args.runtime_trials < 0:
            print(f"error: --runtime-trials must be >= 0 (0: skip the runtime table); got "
                  f"{args.runtime_trials}", file=sys.stderr)
            return 2
        folder = study_dir(args.study_id)
        if not (folder / "study.json").exists():
            print(f"error: no study {args.study_id!r}: {folder / 'study.json'} does not exist",
                  file=sys.stderr)
            return 2
        import json

        from rich.console import Console

        from pipeline.study import STUDY_EXPERIMENT
        from pipeline.tracking import make_tracker

        record = json.loads((folder / "study.json").read_text())
        tracker = make_tracker(bool(record.get("mlflow_run_id")), record["tracking_uri"],
                               STUDY_EXPERIMENT, args.study_id, tags={},
                               resume_run_id=record.get("mlflow_run_id"))  # the study's own run
        status = "FAILED"
        try:
            write_report(folder, out_dir=out, runtime_trials=args.runtime_trials,
                         tracker=tracker, console=Console(stderr=True))
            status = "FINISHED"
        finally:
            tracker.end(status)
        return 0
    try:
        plan = _study_plan(args)
        run_study(plan, address=args.address, out_dir=out, study_id=args.study_id,
                  report=not args.no_report)
    except ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("study interrupted; finished sweeps are in runs/study/ and MLflow", file=sys.stderr)
        return 130
    return 0


def _study_plan(args):
    """The study's plan: conf/study.yaml's (--profile, --tasks, --methods, --seeds); a resumed
    study's own, with --tasks added (run_study refuses other changes)."""
    from pipeline.study import StudyRecord, load_study_plan
    from pipeline.sweep import parse_list

    tasks = parse_list("--tasks", args.tasks) if args.tasks else None
    methods = parse_list("--methods", args.methods, METHOD_NAMES) if args.methods else None
    seeds = parse_list("--seeds", args.seeds, kind=int) if args.seeds else None
    if args.study_id is None:
        return load_study_plan(args.profile or "default", tasks=tasks, methods=methods, seeds=seeds)
    own = StudyRecord.load(args.study_id).plan()
    if not (tasks or args.profile or methods or seeds):
        return own
    return load_study_plan(args.profile or own.profile, tasks=tasks or own.tasks,
                           methods=methods or own.methods,
                           seeds=seeds if seeds is not None else own.seeds)


def _sweep(args, overrides) -> int:
    from pipeline.sweep import SweepRecord, cell_configs, parse_list, run_sweep

    runs_dir = None
    try:
        methods = parse_list("--methods", args.methods or ",".join(COMPARED_METHODS), METHOD_NAMES)
        seeds = parse_list("--seeds", args.seeds or "0,1,2,3", kind=int)
        if args.resume:  # its own grid; output.runs_dir= says where it is
            located = [o for o in overrides if o.startswith("output.runs_dir=")]
            runs_dir = located[-1].split("=", 1)[1] if located else None
            rest = [o for o in overrides if o not in located]
            given = {"methods": methods if args.methods else None,
                     "seeds": seeds if args.seeds else None, "overrides": rest or None}
            methods, seeds, overrides = SweepRecord.load(args.task, args.resume, runs_dir).grid(
                {k: v for k, v in given.items() if v is not None})
        cell_configs(args.task, methods, seeds, overrides)  # every cell valid before Ray starts
    except ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    try:
        run_sweep(args.task, methods, seeds, overrides, address=args.address, resume=args.resume,
                  resume_runs_dir=runs_dir)
    except KeyboardInterrupt:
        print("sweep interrupted; finished cells keep their run folders", file=sys.stderr)
        return 130
    return 0


@contextlib.contextmanager
def sigterm_as_ctrl_c():
    """SIGTERM (`kill`, `timeout`, a stopped RayJob or Kubernetes pod) ends a command the way
    Ctrl-C does: actors stopped, MLflow run KILLED, a resumable checkpoint, exit status 130. It
    re-raises SIGINT, so whatever handles Ctrl-C at that moment handles it (an MLflow write holds
    it). Not where Ctrl-C is ignored (a background job): there SIGTERM must still end the process."""
    if (threading.current_thread() is not threading.main_thread()
            or signal.getsignal(signal.SIGINT) is signal.SIG_IGN
            or signal.getsignal(signal.SIGTERM) is not signal.SIG_DFL):
        yield
        return
    previous = signal.signal(signal.SIGTERM, lambda signum, frame: signal.raise_signal(signal.SIGINT))
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def main(argv: list[str] | None = None) -> int:
    with sigterm_as_ctrl_c():
        return _main(argv)


def _main(argv: list[str] | None) -> int:
    parser = build_parser()
    # key=value overrides may come after options too (`experiment power57 --seed 3 rounds=5`),
    # which a plain nargs="*" positional does not accept: collect those leftovers here.
    args, extra = parser.parse_known_args(argv)
    from envs.policies.conv_passes import conv_passes

    try:
        conv_passes()  # a bad $RADIUM_CONV_PASSES stops here, not when a network is first traced
    except ValueError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    if args.command in ("pretrain", "render"):
        if extra:
            parser.error(f"unrecognized arguments: {' '.join(extra)}")
        return _pretrain(args) if args.command == "pretrain" else _render(args)
    if args.command == "export":
        if extra:
            parser.error(f"unrecognized arguments: {' '.join(extra)}")
        return _export(args)
    if args.command in ("study", "study-report"):
        if extra:
            parser.error(f"unrecognized arguments: {' '.join(extra)}")
        return _study(args)
    unknown = [e for e in extra if e.startswith("-") or "=" not in e]
    if unknown:
        parser.error(f"unrecognized arguments: {' '.join(unknown)}")
    overrides = list(args.overrides) + [e for e in extra if e not in unknown]
    if args.command == "sweep":
        return _sweep(args, overrides)
    if args.method is not None:
        overrides.append(f"method={args.method}")
    if args.seed is not None:
        overrides.append(f"seed={args.seed}")
    if args.executor is not None:
        overrides.append(f"executor={args.executor}")
    if args.no_tracking:
        overrides.append("tracking.enabled=false")
    if args.no_progress:
        overrides.append("output.progress=false")
    from pipeline.checkpoint import CheckpointError
    from pipeline.interrupts import Interrupted

    if args.resume:
        if args.config is not None or args.profile is not None:  # --method, --seed: overrides
            print("error: resume: --config and --profile choose a new run's config; a resumed "
                  "run goes on with its own", file=sys.stderr)
            return 2
        if args.print_config:  # it would start the run instead
            parser.error("--print-config shows a new run's config; a resumed run's own is in "
                         "runs/<task>/<run_id>/checkpoint.npz (and its MLflow params)")
        from pipeline.coordinator import resume_experiment
        from pipeline.progress import startup_display, terminal_console

        console = terminal_console()
        try:
            with startup_display(console, f"resume {args.resume}", enabled=not args.no_progress):
                result = resume_experiment(args.resume, overrides, task=args.task, console=console)
        except (ConfigError, CheckpointError) as err:
            print(f"error: {err}", file=sys.stderr)
            return 2
        except Interrupted as err:
            print(f"interrupted: {err}", file=sys.stderr)
            return 130
        export = result.summary["config"].get("output", {}).get("export_bundle", True)
        return _export_finished_run(result.run_dir, result.summary) if export else 0
    try:
        if args.profile is not None:  # the profile first, so the command line's overrides win
            from pipeline.study import profile_overrides

            overrides = [*profile_overrides(args.profile).get(args.task, ()), *overrides]
        config = load_config(args.task, overrides, path=args.config)
        from envs import make_task
        from pipeline.tuning import kernel_options

        task = make_task(config.task)
        kernel_options(config, task)  # a prior the task cannot have stops before any work
        if config.policy.from_run is not None or config.policy.from_bundle is not None:
            from pipeline.policy_source import chosen_policy

            chosen_policy(config, task)  # a bad policy source too
    except ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    if args.print_config:
        import yaml

        print(yaml.safe_dump(config.to_dict(), sort_keys=False))
        return 0
    from pipeline.coordinator import run_experiment
    from pipeline.progress import startup_display, terminal_console

    console = terminal_console()
    ray_start = "Ray starts its actors, " if config.executor == "ray" else ""
    try:
        with startup_display(console, f"{config.task}/{config.method}",
                             enabled=config.output.progress,
                             text=f"setting up: {ray_start}XLA compiles the kernels..."):
            result = run_experiment(config, console=console)
    except Interrupted as err:
        print(f"interrupted: {err}", file=sys.stderr)
        return 130
    except KeyboardInterrupt:
        print("interrupted before the first checkpoint: nothing to resume; start the run again",
              file=sys.stderr)
        return 130
    return _export_finished_run(result.run_dir, result.summary) if config.output.export_bundle else 0


def _export_finished_run(run_dir, summary: dict) -> int:
    """The end of `experiment`: the run's hardware bundle, also logged to its MLflow run."""
    from hardware_export import BundleError, write_bundle
    from pipeline.runtime import project_dir

    try:
        bundle = write_bundle(run_dir, project_dir() / "bundles")
    except BundleError as err:
        print(f"error: the run finished ({run_dir}) but its bundle could not be written: {err}; "
              f"retry with `make export RUN={summary['run_id']}`", file=sys.stderr)
        return 1
    mlflow_info = summary.get("mlflow") or {}
    if mlflow_info.get("run_id"):
        from pipeline.tracking import open_client

        open_client(mlflow_info["tracking_uri"]).log_artifacts(
            mlflow_info["run_id"], str(bundle), artifact_path="bundle")
    print(f"bundle {bundle}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
