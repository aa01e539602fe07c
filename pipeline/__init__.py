"""Orchestration: typed config, the coordinator, executors, MLflow tracking, run outputs, the CLI."""
