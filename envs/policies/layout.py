"""ParamLayout: named array shapes packed into one flat float32 vector, and back.

Why: RADIUM samples policies as flat vectors (theta: (dim,)); networks want named weight arrays.
A layout is static (hashable), so unflattening inside jit is free slicing and reshaping.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Mapping

import jax.numpy as jnp
import numpy as np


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
        return {name: flat[..., o:o + n].reshape(lead + shape)
                for (name, shape), o, n in zip(self.entries, self.offsets, self.sizes)}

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
