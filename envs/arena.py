"""The rectangular arena and time grid the multi-robot tasks share (centred at 0, SI units).

Why: search and formation both fly agents over [-w/2, w/2] x [-h/2, h/2] on a fixed time step;
one mixin gives both the bounds and the time axis.
"""

from __future__ import annotations

import numpy as np


class ArenaMixin:
    """For frozen dataclasses with fields width, height (m), duration and dt (s)."""

    width: float
    height: float
    duration: float
    dt: float

    @property
    def steps(self) -> int:
        return int(round(self.duration / self.dt))

    @property
    def lower(self) -> np.ndarray:
        """(2,) lower-left corner, m."""
        return np.array([-self.width / 2, -self.height / 2], np.float32)

    @property
    def upper(self) -> np.ndarray:
        """(2,) upper-right corner, m."""
        return -self.lower

    def times(self) -> np.ndarray:
        """(steps + 1,) state times, s."""
        return (np.arange(self.steps + 1) * self.dt).astype(np.float32)
