"""Every executor advances a population one chain per kernel call, so a chain's arithmetic does
not depend on where it runs.

XLA may round a batched kernel differently for another batch size (a vectorised exp over 5
chains against 10), and a Metropolis accept or reject turns that round-off into another chain.
With one chain per call, every process runs the same executable on the same shapes: local,
an actor holding a block of chains, or an actor per chain (tests/test_placement.py checks it
bit for bit). In one process the calls run side by side on a thread per core.
"""

from __future__ import annotations

from typing import Callable, Iterable

import numpy as np

# call(keys, positions, others, tau, stochastic, tuning, adapt) -> numpy (positions, logdensity,
# info, tuning), one chain on the leading axis of each
ChainCall = Callable[..., tuple]


def _rows(tree, start: int, stop: int):
    import jax

    return jax.tree_util.tree_map(lambda a: np.asarray(a)[start:stop], tree)


def run_per_chain(call: ChainCall, keys, positions: np.ndarray, others: np.ndarray, tau, stochastic,
                  tuning, adapt, map_fn: Callable[[Callable, Iterable], Iterable] = map) -> tuple:
    """`call` on each chain (`map_fn`: builtin map runs them one after another, a thread pool's
    map side by side), the outputs stacked back in chain order.

    `keys: (chains, 2)`, `positions: (chains, dim)` and `tuning` (per-chain leaves) are split by
    chain; `others`, `tau`, `stochastic` and `adapt` go to every call as they are.
    """
    import jax

    keys = np.asarray(keys)

    def one(i: int):
        return call(keys[i:i + 1], positions[i:i + 1], others, tau, stochastic,
                    _rows(tuning, i, i + 1), adapt)

    outputs = list(map_fn(one, range(positions.shape[0])))
    return jax.tree_util.tree_map(lambda *a: np.concatenate([np.asarray(x) for x in a]), *outputs)
