"""Process set-up shared by the CLI, tests and benchmarks: project folder and JAX's caches.

Called once before the first JAX computation so every kernel compiles once per machine
(JAX's persistent compilation cache lives in <project dir>/.jax_cache, or $RADIUM_JAX_CACHE_DIR:
on a cluster, a folder every node shares).
"""

from __future__ import annotations

import os
from pathlib import Path

_CONFIGURED = False


def project_dir() -> Path:
    """Where runs/, mlflow.db and .jax_cache live: $RADIUM_PROJECT_DIR, else the working directory."""
    return Path(os.environ.get("RADIUM_PROJECT_DIR", os.getcwd())).resolve()


def configure_jax(cache_dir: str | Path | None = None) -> None:
    """Turn on JAX's persistent compilation cache (idempotent)."""
    global _CONFIGURED
    if _CONFIGURED:
        return
    import jax

    if cache_dir is None:
        cache_dir = os.environ.get("RADIUM_JAX_CACHE_DIR") or project_dir() / ".jax_cache"
    cache = Path(cache_dir)
    cache.mkdir(parents=True, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", str(cache))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", -1)
    _CONFIGURED = True
