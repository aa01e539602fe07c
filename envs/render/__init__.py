"""Differentiable SDF renderer: primitives, posed rigid groups, pinhole camera, sphere tracing
with implicit gradients, depth / RGB images with soft shadows, and PNG output.

Build: scene = Scene((car(pose), Box(...)), ground=Plane(...)); cam = look_at(pos, target);
img = render_rgbd(scene, cam, light_dir, RenderConfig(width=32, height=32)); jit at the caller.
"""

from envs.render.camera import Camera, camera_basis, camera_rays, look_at
from envs.render.config import RenderConfig
from envs.render.objects import car
from envs.render.png import encode_png, write_png
from envs.render.render import RGBD, Hits, render_depth, render_rgbd, trace
from envs.render.sdf import (Box, Cylinder, Group, Plane, Scene, Sphere, Subtract,
                             scene_color, scene_distance, smooth_subtract, smooth_union,
                             yaw_rotation)

__all__ = [
    "Box", "Camera", "Cylinder", "Group", "Hits", "Plane", "RGBD", "RenderConfig", "Scene",
    "Sphere", "Subtract", "camera_basis", "camera_rays", "car", "encode_png", "look_at",
    "render_depth", "render_rgbd", "scene_color", "scene_distance", "smooth_subtract",
    "smooth_union", "trace", "write_png", "yaw_rotation",
]
