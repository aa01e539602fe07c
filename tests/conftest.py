"""Shared test set-up: JAX's persistent compilation cache in the project folder, small configs."""

from __future__ import annotations

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent

from pipeline.runtime import configure_jax  # noqa: E402

configure_jax(ROOT / ".jax_cache")


@pytest.fixture
def isolated_project(tmp_path, monkeypatch):
    """A throw-away project folder: runs/ and mlflow.db land in tmp_path."""
    monkeypatch.setenv("RADIUM_PROJECT_DIR", str(tmp_path))
    return tmp_path
