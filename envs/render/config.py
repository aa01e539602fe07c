"""RenderConfig: resolution, step budgets, sharpness and bounds of the sphere tracer (static).

Why: tasks trade image quality for speed (the paper's renders: 200 march steps, 40 shadow steps;
with an analytic ground and a sky slab far fewer steps reach the same hits, see docs/render.md).
"""

from __future__ import annotations

import dataclasses


@dataclasses.dataclass(frozen=True)
class RenderConfig:
    """Static render settings (hashable: close over it or pass it as a static jit argument)."""
    width: int = 32                  # pixels
    height: int = 32
    march_steps: int = 48            # fixed sphere-tracing budget for primary rays
    march_compact_after: int = 0     # > 0: after this many steps only the still-moving rays march
    march_chunk: int = 512           # on, this many at a time (trace.march); 0: all rays, all steps
    march_restages: tuple = ()       # later ((step, chunk), ...): compact the still-moving rays again
    march_min_step: float = 0.0      # at a compaction, rays whose last step was at most this stop too
    shadow_steps: int = 16           # fixed budget of the soft-shadow march (0: no shadows)
    hard_min_shadow: bool = False    # the shadow march samples the exact min union (no exp per
                                     # term; equal to the smooth one away from junctions)
    sharpness: float = 100.0         # smooth-union sharpness k (union <= min, within log(n)/k)
    hard_min_march: bool = False     # march the exact min union (cheaper), refine on the smooth one
    max_dist: float = 30.0           # rays stop here; depth of a miss is `miss_depth`
    miss_depth: float = 0.0          # depth written where nothing is hit (reference: 0)
    t_min: float = 0.01              # march start along each ray
    hit_tol: float = 2e-2            # a ray hits an object when the distance there is below this
    scene_top: float | None = None   # all objects lie below z = scene_top: rays above it are sky
    grazing_cos: float = 0.05        # |grad f . d| floor in the implicit gradient (grazing hits)
    normal_eps: float = 1e-3         # tetrahedron offset of finite-difference normals
    ambient: float = 0.2             # light that reaches shadowed / back-facing surfaces
    shadow_hardness: float = 8.0     # soft-shadow penumbra factor (larger: harder shadows)
    shadow_start: float = 0.05       # first shadow sample's distance from the surface
    shadow_min_step: float = 0.02
    shadow_max_step: float = 2.0
    sky_color: tuple = (0.5, 0.6, 0.7)
