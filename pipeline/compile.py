"""Ahead-of-time compilation of a run's kernels, several at once.

XLA compiles release the GIL, so on a 2-core machine compiling the repair and the prediction
update side by side roughly halves the start-up of a cold run; results are kept per process.
"""

from __future__ import annotations

import threading
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any, Callable

_COMPILED: dict[tuple, Any] = {}
_LOCK = threading.Lock()


def _signature(args) -> tuple:
    import jax

    return tuple((getattr(a, "shape", ()), str(getattr(a, "dtype", type(a).__name__)))
                 for a in jax.tree_util.tree_leaves(args))


def compiled(jitted: Callable, *args) -> Callable:
    """`jitted.lower(*args).compile()`, cached per (function, argument shapes and dtypes)."""
    key = (id(jitted), _signature(args))
    with _LOCK:
        hit = _COMPILED.get(key)
    if hit is not None:
        return hit[1]
    result = jitted.lower(*args).compile()
    with _LOCK:
        _COMPILED[key] = (jitted, result)  # keep `jitted` alive so its id stays unique
    return result


def compile_in_background(jobs: dict[str, tuple[Callable, tuple]],
                          max_workers: int = 2) -> dict[str, Future]:
    """Start compiling every `name: (jitted, args)` job; returns futures of the compiled callables."""
    pool = ThreadPoolExecutor(max_workers=max_workers, thread_name_prefix="xla-compile")
    futures = {name: pool.submit(compiled, fn, *args) for name, (fn, args) in jobs.items()}
    pool.shutdown(wait=False)
    return futures
