"""Command line: `python -m pipeline experiment TASK [--method M] [--seed S] [key=value ...]`.

Bad input (unknown task, field, type or value) exits with status 2 and a message naming the
field and what is allowed, before any work starts.
"""

from __future__ import annotations

import argparse
import sys

from pipeline.config import EXECUTOR_NAMES, METHOD_NAMES, ConfigError, load_config


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m pipeline",
                                     description="Predict and repair failures with RADIUM.")
    sub = parser.add_subparsers(dest="command", required=True)
    exp = sub.add_parser("experiment", help="run one experiment (conf/<task>.yaml + overrides)")
    exp.add_argument("task", help="task name, e.g. power57")
    exp.add_argument("overrides", nargs="*", metavar="key=value",
                     help="config overrides, e.g. rounds=5 repair.step_size=1e-5")
    exp.add_argument("--method", choices=METHOD_NAMES, help="r1 (RADIUM, MALA), r0 (RMH), "
                     "gd_a, gd_r, l2c; default from the config")
    exp.add_argument("--seed", type=int, help="random seed (default from the config)")
    exp.add_argument("--executor", choices=EXECUTOR_NAMES, help="where chains run")
    exp.add_argument("--config", help="a YAML file instead of conf/<task>.yaml")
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
    sweep.add_argument("--methods", default=",".join(m for m in METHOD_NAMES if m != "ula"),
                       help="comma-separated methods (default: %(default)s)")
    sweep.add_argument("--seeds", default="0,1,2,3", help="comma-separated seeds (default: %(default)s)")
    sweep.add_argument("--address", help="a running Ray cluster (default: $RAY_ADDRESS, else local)")
    return parser


def _sweep(args, overrides) -> int:
    from pipeline.sweep import parse_list, run_sweep

    try:
        methods = parse_list("--methods", args.methods, METHOD_NAMES)
        seeds = parse_list("--seeds", args.seeds, kind=int)
        from pipeline.sweep import cell_configs

        cell_configs(args.task, methods, seeds, overrides)  # every cell valid before Ray starts
    except ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    try:
        run_sweep(args.task, methods, seeds, overrides, address=args.address)
    except KeyboardInterrupt:
        print("sweep interrupted; finished cells keep their run folders", file=sys.stderr)
        return 130
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    # key=value overrides may come after options too (`experiment power57 --seed 3 rounds=5`),
    # which a plain nargs="*" positional does not accept: collect those leftovers here.
    args, extra = parser.parse_known_args(argv)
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
    from pipeline.coordinator import Interrupted

    if args.resume:
        if args.method is not None or args.seed is not None or args.config is not None:
            parser.error("--resume continues a run with its own config: no --method, --seed or --config")
        from pipeline.coordinator import resume_experiment

        try:
            resume_experiment(args.resume, overrides, task=args.task)
        except (ConfigError, CheckpointError) as err:
            print(f"error: {err}", file=sys.stderr)
            return 2
        except Interrupted as err:
            print(f"interrupted: {err}", file=sys.stderr)
            return 130
        return 0
    try:
        config = load_config(args.task, overrides, path=args.config)
    except ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    if args.print_config:
        import yaml

        print(yaml.safe_dump(config.to_dict(), sort_keys=False))
        return 0
    from pipeline.coordinator import run_experiment

    try:
        run_experiment(config)
    except Interrupted as err:
        print(f"interrupted: {err}", file=sys.stderr)
        return 130
    except KeyboardInterrupt:
        print("interrupted before the first round was checkpointed", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
