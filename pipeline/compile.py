"""Ahead-of-time compilation of a run's kernels, several at once.

XLA compiles release the GIL, so on a 2-core machine compiling the repair and the prediction
update side by side roughly halves the start-up of a cold run; results are kept per process.
Tracing and lowering run one at a time (_TRACE_LOCK): JAX 0.10 fails ("Store occupied") when
two threads trace a shared jitted function that calls a custom_jvp (formation5's lambda_2).
"""

from __future__ import annotations

import threading
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any, Callable

_COMPILED: dict[tuple, Any] = {}
_LOCK = threading.Lock()
_TRACE_LOCK = threading.Lock()


def _signature(args) -> tuple:
    """Shape and dtype of each array leaf; the value of every other leaf (a Python scalar may be
    a static argument, baked into the executable: the evaluator's failure level is one)."""
    import jax
    import numpy as np

    return tuple((a.shape, str(a.dtype)) if isinstance(a, (np.ndarray, jax.Array))
                 else (type(a).__name__, repr(a))
                 for a in jax.tree_util.tree_leaves(args))


def compiled(jitted: Callable, *args) -> Callable:
    """`jitted.lower(*args).compile()`, cached per (function, array shapes and dtypes, other
    arguments' values); only the XLA compile runs concurrently with other threads' compiles."""
    key = (id(jitted), _signature(args))
    with _LOCK:
        hit = _COMPILED.get(key)
    if hit is not None:
        return hit[1]
    with _TRACE_LOCK:
        lowered = jitted.lower(*args)
    result = lowered.compile()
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
