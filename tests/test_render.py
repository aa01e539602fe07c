"""The SDF renderer (envs/render): closed-form depths, implicit gradients against finite
differences and the analytic sphere gradient, NaN-free images, jit = eager, smooth CSG sanity.

Tiny images (16x12) and small step budgets; compiled functions are shared by module fixtures.
"""

from __future__ import annotations

import dataclasses
import struct
import zlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs.render import (Box, Cylinder, Group, Plane, RenderConfig, Scene, Sphere, Subtract, car,
                         encode_png, look_at, render_depth, render_rgbd, scene_distance,
                         smooth_subtract, smooth_union, write_png, yaw_rotation)
from envs.render.camera import camera_rays
from envs.render.shade import soft_shadow

W, H = 16, 12
CFG = RenderConfig(width=W, height=H, march_steps=64, shadow_steps=12, sharpness=100.0,
                   max_dist=30.0, hit_tol=1e-3, normal_eps=1e-4)


def arr(*v):
    return jnp.asarray(v, dtype=jnp.float64)


def sphere_scene(center, radius=1.0, car_pose=(-30.0, 0.0, 0.0)):
    """A sphere and a car (behind the camera unless moved) over a ground plane far below: one
    scene structure, so every float64 test shares the same two compiled functions."""
    ground = Plane(arr(0.0, 0.0, -50.0), arr(0.0, 0.0, 1.0), arr(0.5, 0.5, 0.5))
    return Scene((Sphere(center, jnp.asarray(radius, jnp.float64), arr(0.9, 0.2, 0.2)),
                  car(arr(*car_pose))), ground)


def camera64(position=(0.0, 0.0, 1.0), target=(5.0, 0.3, 0.8)):
    return look_at(arr(*position), arr(*target), fov_y=np.deg2rad(60.0))


def sphere_closed_form(camera, center, radius):
    """(depth (H, W), hit mask, |n . d|) by the ray-sphere formula, in numpy float64."""
    o, d, fwd = camera_rays(camera, W, H)
    o, fwd, c = np.asarray(o), np.asarray(fwd), np.asarray(center)
    d = np.stack([np.asarray(x) for x in d], axis=-1)
    oc = c - o
    b = d @ oc
    disc = b * b - (oc @ oc - radius * radius)
    t = b - np.sqrt(np.maximum(disc, 0.0))
    hit = (disc > 0) & (t > 0)
    hitp = o + t[..., None] * d
    n = (hitp - c) / radius
    return t * (d @ fwd), hit, np.abs(np.sum(n * d, axis=-1)), d, o, b, disc


@pytest.fixture(scope="module")
def depth_fn():
    with jax.enable_x64(True):
        yield jax.jit(lambda scene, cam: render_depth(scene, cam, CFG))


@pytest.fixture(scope="module")
def depth_grad_fn():
    """(d depth[i, j] / d scene, d / d camera) for one pixel (i, j): one compile for all."""
    def pixel(scene, cam, i, j):
        return render_depth(scene, cam, CFG)[i, j]
    grad = jax.jit(jax.grad(pixel, argnums=(0, 1)))
    with jax.enable_x64(True):
        yield lambda scene, cam, ij: grad(scene, cam, *ij)


def test_sphere_depth_matches_closed_form(depth_fn):
    with jax.enable_x64(True):
        center = arr(5.0, 0.5, 1.0)
        cam = camera64()
        depth = np.asarray(depth_fn(sphere_scene(center, 1.2), cam))
        ref, hit, cos, *_ = sphere_closed_form(cam, center, 1.2)
        assert hit.sum() > 20 and (~hit).sum() > 20
        clear = hit & (cos > 0.2)
        np.testing.assert_allclose(depth[clear], ref[clear], rtol=0, atol=1e-6)
        assert np.all(depth[~hit] == CFG.miss_depth)


def test_plane_depth_matches_closed_form(depth_fn):
    """The analytic ground and the same plane as a sphere-traced object, against t = -h / (d.n)."""
    with jax.enable_x64(True):
        normal = arr(0.1, -0.2, 1.0) / np.linalg.norm([0.1, -0.2, 1.0])
        plane = Plane(arr(0.0, 0.0, -0.5), normal, arr(0.5, 0.5, 0.5))
        cam = look_at(arr(0.0, 0.0, 2.0), arr(6.0, 1.0, -0.5), fov_y=np.deg2rad(70.0))
        o, d, fwd = camera_rays(cam, W, H)
        d = np.stack([np.asarray(x) for x in d], axis=-1)
        n = np.asarray(normal)
        height = (np.asarray(o) - np.asarray(plane.point)) @ n
        t = -height / (d @ n)
        hit = (d @ n < 0) & (t < CFG.max_dist)
        ref = t * (d @ np.asarray(fwd))
        assert hit.sum() > 20 and (~hit).sum() > 5
        analytic = np.asarray(depth_fn(Scene((), plane), cam))
        np.testing.assert_allclose(analytic[hit], ref[hit], atol=1e-9)
        assert np.all(analytic[~hit] == 0.0)
        marched = np.asarray(depth_fn(Scene((plane,)), cam))
        grazing = np.abs(d @ n) > 0.2  # sphere tracing converges slowly at grazing angles
        np.testing.assert_allclose(marched[hit & grazing], ref[hit & grazing], atol=1e-6)


def test_depth_gradient_matches_analytic_and_finite_differences(depth_grad_fn, depth_fn):
    with jax.enable_x64(True):
        center, radius = arr(5.0, 0.5, 1.0), 1.2
        cam = camera64()
        _, hit, cos, d, o, b, disc = sphere_closed_form(cam, center, radius)
        cand = np.argwhere(hit & (cos > 0.5))
        ij = tuple(int(v) for v in cand[len(cand) // 2])
        g_scene, g_cam = depth_grad_fn(sphere_scene(center, radius), cam, ij)
        # analytic: t = b - sqrt(disc), b = d.(c - o), disc = b^2 - |c - o|^2 + r^2
        dv, oc = d[ij], np.asarray(center) - np.asarray(o)
        root = np.sqrt(disc[ij])
        cosf = dv @ np.asarray(camera_rays(cam, W, H)[2])
        dt_dc = dv - (b[ij] * dv - oc) / root
        dt_dr = -radius / root
        sph = g_scene.objects[0]
        np.testing.assert_allclose(np.asarray(sph.center), dt_dc * cosf, rtol=1e-6, atol=1e-8)
        np.testing.assert_allclose(float(sph.radius), dt_dr * cosf, rtol=1e-6)

        def fd(f, x, eps=1e-6):
            return np.array([(f(x + eps * e) - f(x - eps * e)) / (2 * eps) for e in np.eye(3)])
        fd_c = fd(lambda c: float(depth_fn(sphere_scene(c, radius), cam)[ij]), center)
        np.testing.assert_allclose(np.asarray(sph.center), fd_c, rtol=1e-5, atol=1e-8)
        fd_cam = fd(lambda p: float(depth_fn(sphere_scene(center, radius),
                                             cam._replace(position=p))[ij]), cam.position)
        np.testing.assert_allclose(np.asarray(g_cam.position), fd_cam, rtol=1e-5, atol=1e-8)


def test_car_pose_gradient_matches_finite_differences(depth_fn, depth_grad_fn):
    """A posed rigid group (car): d depth / d (x, y, yaw) at a pixel on its side."""
    with jax.enable_x64(True):
        cam = look_at(arr(-8.0, 0.5, 2.5), arr(0.0, 0.0, 0.8), fov_y=np.deg2rad(50.0))
        far = arr(100.0, 0.0, 0.0)  # the sphere out of view
        ij = (H // 2, W // 2)
        pose = arr(0.0, 0.0, 0.3)
        g = depth_grad_fn(sphere_scene(far, 1.0, pose), cam, ij)[0].objects[1].pose

        def pixel(pose):
            return float(depth_fn(sphere_scene(far, 1.0, pose), cam)[ij])
        eps = 1e-6
        fd = np.array([(pixel(pose + eps * e) - pixel(pose - eps * e)) / (2 * eps)
                       for e in np.eye(3)])
        assert 0 < pixel(pose) < 20 and np.linalg.norm(np.asarray(g)) > 1e-3
        np.testing.assert_allclose(np.asarray(g), fd, rtol=1e-4, atol=1e-7)


def f32(*v):
    return jnp.asarray(v, jnp.float32)


def small_scene(sphere_at=(4.0, 0.0, 0.6)):
    ground = Plane(f32(0, 0, 0), f32(0, 0, 1), f32(0.5, 0.5, 0.5), checker=1.0)
    box = Box(f32(6.0, -1.5, 0.5), f32(0.5, 0.5, 0.5), jnp.float32(0.1), f32(0.2, 0.3, 0.9),
              rot=yaw_rotation(jnp.float32(0.4)))
    return Scene((Sphere(jnp.asarray(sphere_at, jnp.float32), jnp.float32(0.6),
                         f32(0.9, 0.2, 0.2)), box), ground)


def test_images_and_gradients_free_of_nan_including_misses_and_grazing_rays():
    cfg = RenderConfig(width=W, height=H, march_steps=24, shadow_steps=4, scene_top=3.0)
    light = f32(-0.3, -1.0, 1.5)

    def loss(scene, cam):
        img = render_rgbd(scene, cam, light, cfg)
        return jnp.sum(img.rgb) + jnp.sum(img.depth), img
    fn = jax.jit(jax.grad(loss, argnums=(0, 1), has_aux=True))  # one compile: image + gradient
    cams = {
        "scene": look_at(f32(0.0, 0.0, 1.2), f32(5.0, 0.0, 0.5)),
        "sky only": look_at(f32(0.0, 0.0, 1.0), f32(0.0, 0.1, 10.0)),
        "grazing the ground": look_at(f32(0.0, 0.0, 1e-3), f32(10.0, 0.0, 1e-3)),
        "grazing the sphere": look_at(f32(0.0, 0.6, 0.6), f32(4.0, 0.6, 0.6)),
    }
    scene = small_scene()
    for name, cam in cams.items():
        grads, img = fn(scene, cam)
        assert img.rgb.shape == (H, W, 3) and img.depth.shape == (H, W)
        assert np.all(np.isfinite(img.rgb)) and np.all(np.isfinite(img.depth)), name
        assert np.all((img.rgb >= 0) & (img.rgb <= 1)), name
        assert all(np.all(np.isfinite(x)) for x in jax.tree_util.tree_leaves(grads)), name
        if name == "scene":
            assert np.sum(img.depth > 0) > 50 and np.ptp(img.rgb) > 0.2
        if name == "sky only":
            np.testing.assert_allclose(img.rgb, np.broadcast_to(cfg.sky_color, (H, W, 3)),
                                       atol=1e-6)
            assert np.all(img.depth == cfg.miss_depth)


def test_jit_matches_eager(depth_fn):
    with jax.enable_x64(True):
        scene = sphere_scene(arr(5.0, 0.5, 1.0), 1.2, (9.0, -2.0, 0.5))
        cam = camera64(target=(5.0, -0.5, 0.5))
        eager = render_depth(scene, cam, CFG)
        np.testing.assert_allclose(eager, depth_fn(scene, cam), rtol=1e-12, atol=1e-12)
        assert np.sum(eager > 0) > 20  # the scene is actually in view


def test_soft_shadow_gradient_matches_finite_differences():
    """The shadow march is differentiated step by step: its gradient w.r.t. the occluder's
    position is the exact derivative of the visibility it computes (here in a penumbra)."""
    with jax.enable_x64(True):
        cfg = RenderConfig(shadow_steps=24, shadow_hardness=4.0)
        p = (jnp.float64(0.0),) * 3
        light = arr(0.0, 0.0, 1.0)

        def vis(c):
            s = Scene((Sphere(c, jnp.float64(0.5), arr(1, 1, 1)),))
            return soft_shadow(lambda q: scene_distance(s.objects, q, 100.0), p, light, cfg)
        c = arr(0.7, 0.1, 2.0)
        v = float(vis(c))
        assert 0.05 < v < 0.95  # penumbra
        g = np.asarray(jax.grad(vis)(c))
        eps = 1e-6
        fd = np.array([(vis(c + eps * e) - vis(c - eps * e)) / (2 * eps) for e in np.eye(3)])
        np.testing.assert_allclose(g, fd, rtol=1e-5, atol=1e-8)


def test_shadows_marched_on_the_exact_min_union_match_the_smooth_ones_away_from_junctions():
    """hard_min_shadow (the drones' renders) samples min_i d_i in the shadow march: two spheres
    1.5 m apart, a ground in their shadows, and the images agree to 1e-3 with real shadows."""
    ground = Plane(jnp.zeros(3), jnp.asarray([0.0, 0.0, 1.0]), jnp.asarray([0.6, 0.6, 0.6]))
    scene = Scene((Sphere(jnp.asarray([4.0, -0.8, 0.9]), jnp.float32(0.5), jnp.asarray([0.9, 0.2, 0.2])),
                   Sphere(jnp.asarray([4.5, 0.8, 0.7]), jnp.float32(0.4), jnp.asarray([0.2, 0.9, 0.2]))),
                  ground)
    camera = look_at(jnp.asarray([0.0, 0.0, 2.0]), jnp.asarray([4.0, 0.0, 0.5]), fov_y=np.deg2rad(60.0))
    light = jnp.asarray([0.3, 0.2, 1.0])
    cfg = dataclasses.replace(CFG, hit_tol=2e-2, normal_eps=1e-3)
    rgb = {name: np.asarray(jax.jit(lambda sc: render_rgbd(sc, camera, light, c).rgb)(scene))
           for name, c in (("smooth", cfg), ("hard", dataclasses.replace(cfg, hard_min_shadow=True)),
                           ("none", dataclasses.replace(cfg, shadow_steps=0)))}
    assert np.max(np.abs(rgb["smooth"] - rgb["none"])) > 0.2  # the shadows are there
    np.testing.assert_allclose(rgb["hard"], rgb["smooth"], atol=1e-3)


def test_smooth_union_and_subtraction():
    a, b = jnp.array([0.3, -0.2, 1.0, 2.0]), jnp.array([0.5, 0.4, 1.0, -1.0])
    k = 20.0
    u = smooth_union([a, b], k)
    assert np.all(u <= np.minimum(a, b) + 1e-7)
    assert np.all(u >= np.minimum(a, b) - np.log(2) / k - 1e-7)
    np.testing.assert_allclose(smooth_union([a, b + 5.0], k), a, atol=1e-6)  # far apart: min
    s = smooth_subtract(a, b, k)  # smooth max(a, -b)
    assert np.all(s >= np.maximum(a, -b) - 1e-7)
    assert np.all(s <= np.maximum(a, -b) + np.log(2) / k + 1e-7)
    # a sphere with a smaller sphere cut out: inside the cut is outside the solid
    hollow = Subtract(Sphere(f32(0, 0, 0), jnp.float32(1.0), f32(1, 1, 1)),
                      Sphere(f32(0, 0, 0), jnp.float32(0.5), f32(1, 1, 1)), sharpness=100.0)
    pts = (jnp.array([0.0, 0.75, 2.0]), jnp.zeros(3), jnp.zeros(3))
    d = np.asarray(scene_distance((hollow,), pts, 100.0))
    assert d[0] > 0.4 and d[1] < -0.2 and d[2] > 0.9
    np.testing.assert_allclose(d[2], 1.0, atol=1e-3)


def test_primitive_distances_and_posed_group():
    pts = (jnp.array([2.0, 0.0, 0.0, 3.0]), jnp.array([0.0, 0.0, 1.7, 0.0]),
           jnp.array([0.0, 0.0, 0.0, 2.0]))
    box = Box(f32(0, 0, 0), f32(1.0, 0.5, 0.5), jnp.float32(0.1), f32(1, 1, 1))
    cyl = Cylinder(f32(0, 0, 0), jnp.float32(0.5), jnp.float32(1.0), f32(1, 1, 1), axis=0)
    db = np.asarray(scene_distance((box,), pts, 100.0))
    np.testing.assert_allclose(db[:3], [1.0, -0.5, 1.2], atol=1e-5)
    dc = np.asarray(scene_distance((cyl,), pts, 100.0))
    np.testing.assert_allclose(dc[:3], [1.0, -0.5, 1.2], atol=1e-5)
    np.testing.assert_allclose(dc[3], np.hypot(2.0, 1.5), atol=1e-6)  # corner: exact
    # a group posed by (x, y, yaw) equals its parts moved and rotated by hand
    pose = f32(1.0, -2.0, 0.7)
    grouped = Group(pose, (box,))
    by_hand = Box(f32(1.0, -2.0, 0.0), box.half_size, box.rounding, box.color,
                  rot=yaw_rotation(pose[2]))
    q = tuple(jax.random.normal(jax.random.PRNGKey(i), (50,)) * 2 for i in range(3))
    np.testing.assert_allclose(scene_distance((grouped,), q, 100.0),
                               scene_distance((by_hand,), q, 100.0), atol=1e-5)


def test_png_roundtrip(tmp_path):
    img = np.random.default_rng(0).random((5, 7, 3))
    path = write_png(tmp_path / "x.png", img, scale=2)
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    width, height = struct.unpack(">II", data[16:24])
    assert (width, height) == (14, 10)
    idat = data[data.index(b"IDAT") + 4:data.index(b"IEND") - 8]
    raw = np.frombuffer(zlib.decompress(idat), np.uint8).reshape(10, 1 + 14 * 3)
    assert np.all(raw[:, 0] == 0)
    expect = (np.clip(img, 0, 1) * 255 + 0.5).astype(np.uint8).repeat(2, 0).repeat(2, 1)
    np.testing.assert_array_equal(raw[:, 1:].reshape(10, 14, 3), expect)
    assert encode_png(np.zeros((3, 4), np.uint8))[25] == 0  # grey colour type


def test_isolated_custom_vjp_matches_plain_gradient():
    """`isolated` (cond boundary, recompute-in-backward VJP) has fn's value and gradient, with
    boolean / integer arguments passed through (float0 cotangents)."""
    from envs.render.trace import isolated

    def fn(scene, x, mask):
        d = scene_distance(scene.objects, (x, x * 0.5, x * 0.1), 100.0)
        return jnp.where(mask, d, 0.0) ** 2, jnp.sum(d)
    scene = small_scene()
    x = jnp.linspace(-1.0, 7.0, 11, dtype=jnp.float32)
    mask = x > 0.0

    def loss(f, scene, x):
        a, b = f(scene, x, mask)
        return jnp.sum(a * jnp.cos(x)) + 0.3 * b
    ref = jax.grad(lambda s, x: loss(fn, s, x), argnums=(0, 1))(scene, x)
    got = jax.jit(jax.grad(lambda s, x: loss(lambda *a: isolated(fn, *a), s, x),
                           argnums=(0, 1)))(scene, x)
    for r, g in zip(jax.tree_util.tree_leaves(ref), jax.tree_util.tree_leaves(got)):
        np.testing.assert_allclose(g, r, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(isolated(fn, scene, x, mask)[0], fn(scene, x, mask)[0], atol=0)



def test_compacted_march_equals_the_full_march():
    """RenderConfig.march_compact_after: after a few steps only the still-moving rays march on,
    in chunks (several here: 192 rays, chunks of 16); depths and their gradient match the full
    march, under vmap too, and a march where no ray moves skips the chunk loop."""
    import dataclasses
    import importlib

    trace = importlib.import_module("envs.render.trace")  # the module (envs.render.trace is a function)
    compact = dataclasses.replace(CFG, march_compact_after=6, march_chunk=16)
    centers = np.asarray([[5.0, 0.5, 1.0], [4.0, -0.8, 0.6], [6.5, 1.5, 1.4]])
    with jax.enable_x64(True):
        cam = camera64()
        scenes = [sphere_scene(arr(*c), 1.1, car_pose=(7.0, -1.5, 0.4)) for c in centers]
        full = jax.jit(lambda s: render_depth(s, cam, CFG))
        fast = jax.jit(lambda s: render_depth(s, cam, compact))
        for s in scenes:
            np.testing.assert_allclose(np.asarray(fast(s)), np.asarray(full(s)), rtol=1e-12, atol=1e-12)
        batched = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *scenes)
        np.testing.assert_allclose(np.asarray(jax.jit(jax.vmap(lambda s: render_depth(s, cam, compact)))(batched)),
                                   np.asarray(jnp.stack([full(s) for s in scenes])), rtol=1e-12, atol=1e-12)

        def pixel_depth(cfg):
            return jax.jit(jax.grad(lambda c: render_depth(sphere_scene(c, 1.1), cam, cfg)[6, 8]))
        c0 = arr(*centers[0])
        np.testing.assert_allclose(np.asarray(pixel_depth(compact)(c0)), np.asarray(pixel_depth(CFG)(c0)),
                                   rtol=1e-10, atol=1e-12)

    t_near = jnp.linspace(0.1, 1.0, 40).reshape(5, 8)
    dirs = tuple(jnp.full((5, 8), v) for v in (1.0, 0.0, 0.0))
    still = trace.march(lambda p: jnp.zeros_like(p[0]), jnp.zeros(3), dirs, t_near, t_near + 1.0,
                        steps=20, compact_after=3, chunk=16)
    np.testing.assert_array_equal(np.asarray(still), np.asarray(t_near))
    with pytest.raises(ValueError, match="one origin"):
        trace.march(lambda p: jnp.zeros_like(p[0]), dirs, dirs, t_near, t_near + 1.0,
                    steps=20, compact_after=3, chunk=16)
    with pytest.raises(ValueError, match="march_chunk"):
        trace.march(lambda p: jnp.zeros_like(p[0]), jnp.zeros(3), dirs, t_near, t_near + 1.0,
                    steps=20, compact_after=3, chunk=0)


def test_restaged_march_equals_the_full_march_and_min_step_stops_converged_rays():
    """RenderConfig.march_restages compacts the still-moving rays again at later steps (chunks
    of 16 and 8 here, several each): the full march's depths, under vmap too. march_min_step
    also stops the rays whose last step was below it: some depths move, by well under 1e-5."""
    import dataclasses
    import importlib

    trace = importlib.import_module("envs.render.trace")
    staged = dataclasses.replace(CFG, march_compact_after=4, march_chunk=64,
                                 march_restages=((10, 16), (20, 8)))
    centers = np.asarray([[5.0, 0.5, 1.0], [4.0, -0.8, 0.6], [6.5, 1.5, 1.4]])
    with jax.enable_x64(True):
        cam = camera64()
        scenes = [sphere_scene(arr(*c), 1.1, car_pose=(7.0, -1.5, 0.4)) for c in centers]
        full = jax.jit(lambda s: render_depth(s, cam, CFG))
        reference = np.stack([np.asarray(full(s)) for s in scenes])
        batched = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *scenes)
        depths = {}
        for cfg, tol in ((staged, 1e-12), (dataclasses.replace(staged, march_min_step=1e-7), 1e-5)):
            fast = jax.jit(lambda s, cfg=cfg: render_depth(s, cam, cfg))
            depths[cfg.march_min_step] = np.stack([np.asarray(fast(s)) for s in scenes])
            np.testing.assert_allclose(depths[cfg.march_min_step], reference, rtol=0, atol=tol)
            np.testing.assert_allclose(np.asarray(jax.jit(jax.vmap(fast))(batched)), reference,
                                       rtol=0, atol=tol)
        assert not np.array_equal(depths[1e-7], depths[0.0])  # some rays did stop early

    t_near = jnp.linspace(0.1, 1.0, 40).reshape(5, 8)
    dirs = tuple(jnp.full((5, 8), v) for v in (1.0, 0.0, 0.0))
    zero = lambda p: jnp.zeros_like(p[0])  # noqa: E731
    for restages, message in ((((3, 8),), "after the one before"), (((25, 8),), "below march_steps"),
                              (((8, 0),), "chunks must be >= 1")):
        with pytest.raises(ValueError, match=message):
            trace.march(zero, jnp.zeros(3), dirs, t_near, t_near + 1.0, steps=20, compact_after=3,
                        chunk=16, restages=restages)
    with pytest.raises(ValueError, match="march_min_step"):
        trace.march(zero, jnp.zeros(3), dirs, t_near, t_near + 1.0, steps=20, compact_after=3,
                    chunk=16, min_step=-1.0)
    with pytest.raises(ValueError, match="need a first compaction"):
        trace.march(zero, jnp.zeros(3), dirs, t_near, t_near + 1.0, steps=20, compact_after=0,
                    restages=((8, 16),))
