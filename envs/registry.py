"""Maps task names to constructors; `make_task(name)` is the only way the pipeline gets a task.

Besides the built-in tasks, modules named in $RADIUM_TASK_MODULES (os.pathsep-separated module
names or .py files) are imported on first use and may call `register_task`: that is how a user's
own task, or a test's, reaches Ray actors, which rebuild tasks by name in their own processes.
"""

from __future__ import annotations

import functools
import importlib
import importlib.util
import os
from pathlib import Path
from typing import Callable

from envs.task import Task


def _power(case: str) -> Callable[[], Task]:
    def build() -> Task:
        from envs.power.task import make_power_task
        return make_power_task(case)
    return build


def _search(name: str) -> Callable[[], Task]:
    def build() -> Task:
        from envs.search.task import make_search_task
        return make_search_task(name)
    return build


def _formation(n: int) -> Callable[[], Task]:
    def build() -> Task:
        from envs.formation.task import make_formation_task
        return make_formation_task(n)
    return build


def _vision(module: str, factory: str, *args) -> Callable[[], Task]:
    """A vision task built by `envs.<module>.task.<factory>(*args)` (imported on first use)."""
    def build() -> Task:
        return getattr(importlib.import_module(f"envs.{module}.task"), factory)(*args)
    return build


_REGISTRY: dict[str, Callable[[], Task]] = {
    "power14": _power("case14"),
    "power57": _power("case57"),
    "search3v5": _search("search3v5"),
    "search6v10": _search("search6v10"),
    "search12v20": _search("search12v20"),
    "formation5": _formation(5),
    "formation10": _formation(10),
    "highway": _vision("highway", "make_highway_task", "highway"),
    "highway_car": _vision("highway", "make_highway_task", "highway_car"),
    "intersection": _vision("intersection", "make_intersection_task"),
    "drone_static": _vision("drone", "make_drone_task", "drone_static"),
    "drone_dynamic": _vision("drone", "make_drone_task", "drone_dynamic"),
    "grasp_box": _vision("grasp", "make_grasp_task", "grasp_box"),
    "grasp_mug": _vision("grasp", "make_grasp_task", "grasp_mug"),
}
VISION_TASKS = ("highway", "highway_car", "intersection", "drone_static", "drone_dynamic",
                "grasp_box", "grasp_mug")
# Where each vision task's `pretrain(task_name, key, quick=False) -> (theta0, info)` lives.
PRETRAIN_MODULES = {"highway": "highway", "highway_car": "highway", "intersection": "intersection",
                    "drone_static": "drone", "drone_dynamic": "drone",
                    "grasp_box": "grasp", "grasp_mug": "grasp"}


def pretrainer(name: str) -> Callable:
    """The function that trains task `name`'s initial policy theta0 (vision tasks only)."""
    if name not in PRETRAIN_MODULES:
        raise UnknownTaskError(f"task {name!r} has no pretraining (its theta0 is random); tasks "
                               f"with a pretrained policy: {', '.join(PRETRAIN_MODULES)}")
    return importlib.import_module(f"envs.{PRETRAIN_MODULES[name]}.pretrain").pretrain

TASK_NAMES: tuple[str, ...] = tuple(sorted(_REGISTRY))  # the built-in tasks
TASK_MODULES_ENV = "RADIUM_TASK_MODULES"
_loaded_modules: set[str] = set()


def register_task(name: str, build: Callable[[], Task]) -> None:
    """Add a task constructor under `name` (a plugin module calls this when imported)."""
    if name in TASK_NAMES:
        raise ValueError(f"task name {name!r} is a built-in task")
    _REGISTRY[name] = build


def _load_task_modules() -> None:
    for entry in filter(None, os.environ.get(TASK_MODULES_ENV, "").split(os.pathsep)):
        if entry in _loaded_modules:
            continue
        if entry.endswith(".py"):
            path = Path(entry)
            if not path.is_file():
                raise ImportError(f"${TASK_MODULES_ENV}: no such file {entry}")
            spec = importlib.util.spec_from_file_location(f"radium_task_plugin_{path.stem}", path)
            module = importlib.util.module_from_spec(spec)
            spec.loader.exec_module(module)
        else:
            importlib.import_module(entry)
        _loaded_modules.add(entry)


def task_names() -> tuple[str, ...]:
    """Every task `make_task` knows: the built-in ones and those of $RADIUM_TASK_MODULES."""
    _load_task_modules()
    return tuple(sorted(_REGISTRY))


class UnknownTaskError(KeyError):
    def __str__(self) -> str:  # KeyError quotes its message; keep it readable
        return self.args[0]


@functools.lru_cache(maxsize=None)
def make_task(name: str) -> Task:
    """The task called `name` (cached: building network data and kernels happens once)."""
    known = task_names()
    try:
        build = _REGISTRY[name]
    except KeyError:
        raise UnknownTaskError(f"unknown task {name!r}; known tasks: {', '.join(known)}") from None
    return build()
