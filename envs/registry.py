"""Maps task names to constructors; `make_task(name)` is the only way the pipeline gets a task."""

from __future__ import annotations

import functools
from typing import Callable

from envs.task import Task


def _power(case: str) -> Callable[[], Task]:
    def build() -> Task:
        from envs.power.task import make_power_task
        return make_power_task(case)
    return build


_REGISTRY: dict[str, Callable[[], Task]] = {
    "power14": _power("case14"),
    "power57": _power("case57"),
}

TASK_NAMES: tuple[str, ...] = tuple(sorted(_REGISTRY))


class UnknownTaskError(KeyError):
    def __str__(self) -> str:  # KeyError quotes its message; keep it readable
        return self.args[0]


@functools.lru_cache(maxsize=None)
def make_task(name: str) -> Task:
    """The task called `name` (cached: building network data and kernels happens once)."""
    try:
        build = _REGISTRY[name]
    except KeyError:
        raise UnknownTaskError(
            f"unknown task {name!r}; known tasks: {', '.join(TASK_NAMES)}") from None
    return build()
