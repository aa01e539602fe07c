"""ParamLayout: named array shapes packed into one flat float32 vector, and back.

Why: RADIUM samples policies as flat vectors (theta: (dim,)); networks want named weight arrays.
A layout is static (hashable), so unflattening inside jit is free slicing and reshaping, and its
reverse pass is one concatenation (see `split_flat`).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Mapping

import jax
import jax.numpy as jnp
import numpy as np


@functools.partial(jax.custom_vjp, nondiff_argnums=(1,))
def split_flat(flat: jnp.ndarray, sizes: tuple[int, ...]) -> tuple[jnp.ndarray, ...]:
    """flat: (..., sum(sizes)) -> consecutive pieces (..., sizes[i]), the inverse of concatenating.

    Why a custom reverse pass: JAX transposes each slice into a zero-padded full-length vector
    and adds them up, one (size,) add per piece; XLA:CPU ran that as 17 passes over the U-Net's
    266,247 weights (benchmarks/results/unflatten.json). The pieces tile the vector, so the
    cotangent is their concatenation: the same floats (x + 0 = x), in one pass."""
    if sum(sizes) != flat.shape[-1]:
        raise ValueError(f"split_flat: sizes sum to {sum(sizes)}, the last axis has {flat.shape[-1]}")
    offsets = np.cumsum((0,) + tuple(sizes))
    return tuple(flat[..., int(a):int(b)] for a, b in zip(offsets[:-1], offsets[1:]))


def _split_flat_fwd(flat, sizes):
    return split_flat(flat, sizes), None


def _split_flat_bwd(sizes, _, cotangents):
    return (jnp.concatenate(cotangents, axis=-1),)


split_flat.defvjp(_split_flat_fwd, _split_flat_bwd)


@dataclasses.dataclass(frozen=True)
class ParamLayout:
    """Ordered (name, shape) entries; `size` floats in all, entry i at [offsets[i], +numel)."""

    entries: tuple[tuple[str, tuple[int, ...]], ...]

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(name for name, _ in self.entries)

    @property
    def sizes(self) -> tuple[int, ...]:
        return tuple(math.prod(shape) for _, shape in self.entries)

    @property
    def offsets(self) -> tuple[int, ...]:
        return tuple(int(o) for o in np.cumsum((0,) + self.sizes[:-1]))

    @property
    def size(self) -> int:
        return sum(self.sizes)

    def unflatten(self, flat) -> dict:
        """flat: (..., size) -> {name: (..., *shape)} (leading batch axes are kept)."""
        if flat.shape[-1] != self.size:
            raise ValueError(f"flat parameters have {flat.shape[-1]} entries, layout wants {self.size}")
        lead = flat.shape[:-1]
        if isinstance(flat, np.ndarray):  # host arrays (exports) stay numpy: nothing to differentiate
            pieces = tuple(flat[..., o:o + n] for o, n in zip(self.offsets, self.sizes))
        else:
            pieces = split_flat(flat, self.sizes) if self.entries else ()
        return {name: piece.reshape(lead + shape) for (name, shape), piece in zip(self.entries, pieces)}

    def flatten(self, params: Mapping) -> jnp.ndarray:
        """{name: array} -> (size,) float32, in layout order; missing or misshaped names fail."""
        parts = []
        for name, shape in self.entries:
            if name not in params:
                raise KeyError(f"parameter {name!r} missing (layout: {', '.join(self.names)})")
            value = jnp.asarray(params[name], jnp.float32)
            if value.shape != shape:
                raise ValueError(f"parameter {name!r} has shape {value.shape}, layout wants {shape}")
            parts.append(value.reshape(-1))
        return jnp.concatenate(parts) if parts else jnp.zeros((0,), jnp.float32)

    def concat(self, other: "ParamLayout", prefix: str = "") -> "ParamLayout":
        """This layout followed by `other` (its names prefixed), e.g. a residual net after a plan."""
        return ParamLayout(self.entries + tuple((prefix + n, s) for n, s in other.entries))

    def describe(self) -> list[dict]:
        """[{name, shape, offset, size}] for manifests and docs."""
        return [{"name": n, "shape": list(s), "offset": o, "size": k}
                for (n, s), o, k in zip(self.entries, self.offsets, self.sizes)]
