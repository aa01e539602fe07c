"""Tasks: pure, differentiable simulators with priors behind one interface (`envs.task.Task`).

The names below load on first use (PEP 562), so that `import envs.atomic` (file writing, used by
hardware_export's Parquet readers and writers) does not import JAX.
"""

from __future__ import annotations

import importlib

_EXPORTS = {"Block": "envs.task", "Task": "envs.task", "TASK_NAMES": "envs.registry",
            "make_task": "envs.registry", "register_task": "envs.registry",
            "task_names": "envs.registry"}
__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'envs' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
