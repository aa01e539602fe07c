"""The grasp tasks behind the Task interface: dims, priors, the rendered depth and affordance, the
per-pixel MSE cost, its gradients, pretraining and the theta0 files.

Why: pins grasp_box / grasp_mug to the spec (4-d phi with its Gaussian prior, a 266,247-weight
U-Net, J* = 0.003) and to the scene geometry with closed forms (table depth) and occlusion.
"""

from __future__ import annotations

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs.weights as weights
from envs.grasp import scene as gs
from envs.grasp.pretrain import pretrain
from envs.grasp.task import KINDS, make_grasp_task, policy_network

# each object's own render (the box marches the exact min union) with fewer march steps
CHEAP = {kind: gs.render_config(kind, march_steps=24) for kind in gs.OBJECTS}
NET = policy_network()
THETA = np.asarray(NET.init(jax.random.PRNGKey(3)))
NOMINAL = jnp.asarray([0.0, 0.0, np.pi / 2, -0.5], jnp.float32)


@pytest.fixture(scope="module", params=["grasp_box", "grasp_mug"])
def task(request):
    return make_grasp_task(request.param, render=CHEAP[KINDS[request.param]], theta0=THETA)


def _zero_output(theta):
    """theta whose mask is ~0 everywhere (output bias -30): J is then mean(true affordance^2)."""
    p = NET.layout.unflatten(jnp.asarray(theta))
    p["dec2/b"] = jnp.full_like(p["dec2/b"], -30.0)
    p["dec2/w"] = jnp.zeros_like(p["dec2/w"])
    return NET.layout.flatten(p)


def test_dims_blocks_and_metadata(task):
    assert (task.theta_dim, task.phi_dim, task.failure_level) == (266_247, 4, 0.003)
    assert NET.size == 266_247
    assert [b.name for b in task.phi_blocks] == ["object_x", "object_y", "rotation", "distractor_y"]
    assert len(task.theta_blocks) == len(NET.layout.entries)
    assert task.theta_blocks[-1].stop == 266_247
    meta = json.loads(json.dumps(task.metadata))
    assert meta["network"]["parameters"] == 266_247 and meta["image"]["width"] == 64
    thetas = task.init_theta(jax.random.PRNGKey(0), 3)
    assert thetas.shape == (3, 266_247) and np.array_equal(np.asarray(thetas[2]), THETA)


def test_phi_prior(task):
    phi = np.asarray(task.sample_phi(jax.random.PRNGKey(1), 4000))
    assert phi.shape == (4000, 4) and np.all(np.isfinite(phi))
    np.testing.assert_allclose(phi.mean(0), [0.0, 0.0, np.pi / 2, -0.5], atol=0.04)
    np.testing.assert_allclose(phi.std(0), [0.1, 0.1, np.pi / 4, 0.5], rtol=0.05)
    lp = float(task.phi_logprior(NOMINAL))
    expect = -np.sum(np.log([0.1, 0.1, np.pi / 4, 0.5])) - 2.0 * np.log(2.0 * np.pi)
    assert lp == pytest.approx(expect, rel=1e-5)
    moved = float(task.phi_logprior(NOMINAL + jnp.asarray([0.1, 0, 0, 0])))
    assert moved == pytest.approx(lp - 0.5)


def test_theta_prior_peaks_at_theta0(task):
    lp0 = float(task.theta_logprior(jnp.asarray(THETA)))
    assert lp0 == pytest.approx(-0.5 * np.log(2 * np.pi), rel=1e-5)
    moved = float(task.theta_logprior(jnp.asarray(THETA) + 0.5))
    assert moved == pytest.approx(lp0 - 0.125, rel=1e-4)


def test_table_depth_matches_closed_form():
    """With the object and distractor out of view, the central pixels see the table plane."""
    phi = jnp.asarray([3.0, 3.0, 0.0, 3.0], jnp.float32)
    obs = jax.jit(lambda p: gs.observe("box", p, CHEAP["box"]))(phi)
    centre = float(jnp.mean(obs.depth[31:33, 31:33]))
    # centre ray (1, 0, -1)/sqrt(2) from (-1, 0, 1) meets z = -0.04 at depth 1.04 sqrt(2)
    assert centre == pytest.approx(1.04 * np.sqrt(2.0), abs=2e-3)
    assert float(jnp.max(obs.affordance)) == 0.0 and float(jnp.min(obs.depth)) >= 0.0
    assert float(obs.depth[0, 0]) == 0.0  # top row: table beyond 2 m reads 0


def test_affordance_occlusion(task):
    kind = task.metadata["object"]
    observe = jax.jit(lambda p: gs.observe(kind, p, CHEAP[kind]))
    clear = observe(NOMINAL.at[3].set(-1.5))
    hidden = observe(NOMINAL.at[3].set(0.0))       # distractor between camera and object
    assert float(jnp.sum(clear.affordance)) > 5.0
    # the distractor's top hides the object's lower part (box: -42 %, mug: -15 %, measured)
    assert float(jnp.sum(hidden.affordance)) < 0.9 * float(jnp.sum(clear.affordance))
    assert float(jnp.max(clear.affordance)) <= 1.0 and float(jnp.min(clear.affordance)) >= 0.0


def test_box_marches_the_exact_min_union_and_sees_the_smooth_one():
    """The box's render marches the exact min union and refines on the smooth one (cheaper: no
    exp per term). On prior draws its depth and affordance equal the smooth march's but for a
    pixel or two at the silhouette. The mug keeps the smooth march: there the exact min misses
    the handle's 2 cm fillet (rays that graze it see the table behind), which this test shows."""
    phis = make_grasp_task("grasp_box", render=CHEAP["box"], theta0=THETA).sample_phi(
        jax.random.PRNGKey(8), 8)
    assert gs.HARD_MIN_MARCH == {"box": True, "mug": False}
    for kind in gs.OBJECTS:
        cfg = gs.render_config(kind, hard_min_march=True)
        smooth = dataclasses.replace(cfg, hard_min_march=False)
        exact, reference = (jax.jit(jax.vmap(lambda p, c=c: gs.observe(kind, p, c)))(phis)
                            for c in (cfg, smooth))
        depth_error = np.abs(np.asarray(exact.depth) - np.asarray(reference.depth))
        if kind == "box":  # a silhouette ray within the hit tolerance may flip (19 of 4.1 M pixels)
            assert np.sum(depth_error > 1e-3) <= 3, np.sum(depth_error > 1e-3)
            assert np.median(depth_error) < 1e-6
            aff_error = np.abs(np.asarray(exact.affordance) - np.asarray(reference.affordance))
            assert np.sum(aff_error > 1e-3) <= 3, np.sum(aff_error > 1e-3)
        else:
            assert np.sum(depth_error > 1e-2) >= 8, np.sum(depth_error > 1e-2)


def test_mug_march_schedule_sees_what_one_compaction_sees():
    """The mug marches with three compactions and stops rays whose last step was below 1e-5 m
    (envs/grasp/scene.MARCH_SCHEDULE): on prior draws its depth and affordance equal those of
    one compaction after 16 steps (the box's schedule) to well under a millimetre."""
    kind = "mug"
    phis = make_grasp_task("grasp_mug", render=CHEAP[kind], theta0=THETA).sample_phi(
        jax.random.PRNGKey(9), 8)
    cfg = gs.render_config(kind)
    assert cfg.march_restages and cfg.march_min_step > 0
    one = dataclasses.replace(cfg, march_compact_after=16, march_chunk=256, march_restages=(),
                              march_min_step=0.0)
    staged, reference = (jax.jit(jax.vmap(lambda p, c=c: gs.observe(kind, p, c)))(phis)
                         for c in (cfg, one))
    depth_error = np.abs(np.asarray(staged.depth) - np.asarray(reference.depth))
    assert depth_error.max() < 2e-4, depth_error.max()
    assert np.sum(depth_error > 1e-6) <= 8, np.sum(depth_error > 1e-6)
    aff_error = np.abs(np.asarray(staged.affordance) - np.asarray(reference.affordance))
    assert aff_error.max() < 1e-3, aff_error.max()
    assert gs.render_config(kind, march_steps=24).march_restages == ((16, 128),)


def test_simulate_cost_formula_and_jit_matches_eager():
    """A network that predicts ~0 everywhere costs mean(true affordance^2), which fails J*;
    simulate runs eagerly here and its cost equals the jitted cost."""
    task = make_grasp_task("grasp_box", render=CHEAP["box"], theta0=THETA)
    phi = NOMINAL.at[3].set(-1.5)
    out = task.simulate(_zero_output(THETA), phi)
    jitted = float(jax.jit(task.cost)(_zero_output(THETA), phi))
    assert float(out["cost"]) == pytest.approx(jitted, rel=1e-5, abs=1e-8)
    assert out["camera_depth"].shape == (1, 64, 64) and out["fingers_pred"].shape == (1, 6)
    assert out["affordance_pred"].shape == (1, 64, 64) and out["reward"].shape == (1,)
    truth = gs.observe("box", phi, CHEAP["box"]).affordance
    np.testing.assert_allclose(out["affordance_true"][0], truth, atol=1e-6)
    assert float(out["cost"]) == pytest.approx(float(jnp.mean(truth ** 2)), rel=1e-4)
    assert float(out["cost"]) > task.failure_level
    # yaw pi/2 turns the body's +y face to world -x
    np.testing.assert_allclose(out["fingers_true"][0], [-0.1, 0.0, 0.21, 0.1, 0.0, 0.21], atol=1e-6)


def test_cost_grid_equals_the_per_pair_costs_and_their_gradients():
    """The samplers' grid renders each scene once and runs the U-Net one policy at a time; it
    equals J pair by pair, and its gradients w.r.t. the policies and the scenes equal those of
    the generic grid that renders every pair (envs.task.per_policy_cost_grid)."""
    from envs.task import per_policy_cost_grid

    task = make_grasp_task("grasp_box", render=CHEAP["box"], theta0=THETA)
    thetas = jnp.asarray(THETA)[None] + 0.01 * jax.random.normal(jax.random.PRNGKey(4), (2, NET.size))
    phis = task.sample_phi(jax.random.PRNGKey(5), 3)
    cost = jax.jit(task.cost)
    pairs = np.array([[float(cost(th, ph)) for ph in phis] for th in thetas])
    grid = np.asarray(jax.jit(task.cost_grid)(thetas, phis))
    assert grid.shape == (2, 3) and len(set(pairs.ravel())) == 6
    np.testing.assert_allclose(grid, pairs, rtol=1e-5, atol=1e-9)
    probe = jax.random.uniform(jax.random.PRNGKey(6), (2, 3))
    grads = [jax.jit(jax.grad(lambda th, ph, g=g: jnp.sum(g(th, ph) * probe), argnums=(0, 1)))(thetas, phis)
             for g in (task.cost_grid, per_policy_cost_grid(task.cost))]
    for ours, generic in zip(*grads):
        assert float(jnp.linalg.norm(generic)) > 0.0
        np.testing.assert_allclose(ours, generic, rtol=1e-4, atol=1e-5 * float(jnp.max(jnp.abs(generic))))


def test_mug_affordance_follows_the_handle():
    """Rotation +pi/2 puts the handle at world +y (image left: the camera's right is -y)."""
    observe = jax.jit(lambda p: gs.observe("mug", p, CHEAP["mug"]))
    cols = jnp.arange(64, dtype=jnp.float32)

    def centroid(rotation):
        a = observe(NOMINAL.at[2].set(rotation).at[3].set(-1.5)).affordance
        return float(jnp.sum(a * cols[None, :]) / jnp.sum(a))

    assert centroid(np.pi / 2) < 31.5 - 2.0 and centroid(-np.pi / 2) > 31.5 + 2.0


def test_cost_gradients_finite():
    task = make_grasp_task("grasp_box", render=gs.render_config("box", march_steps=12), theta0=THETA)
    phi = NOMINAL.at[3].set(-1.0)
    theta = jnp.asarray(THETA)
    value, (g_theta, g_phi) = jax.jit(jax.value_and_grad(task.cost, argnums=(0, 1)))(theta, phi)
    assert np.isfinite(float(value)) and value > 0.0
    assert np.all(np.isfinite(g_theta)) and np.all(np.isfinite(g_phi))
    assert float(jnp.linalg.norm(g_theta)) > 0.0 and float(jnp.linalg.norm(g_phi[:3])) > 0.0


def test_pretrain_quick_returns_a_policy():
    theta, info = pretrain("grasp_mug", jax.random.PRNGKey(0), quick=True)
    assert theta.shape == (266_247,) and theta.dtype == np.float32 and np.all(np.isfinite(theta))
    for key in ("method", "train_examples", "steps", "final_training_loss", "test_size",
                "test_failure_rate", "test_mean_cost"):
        assert key in info
    assert 0.0 <= info["test_failure_rate"] <= 1.0
    with pytest.raises(ValueError):
        pretrain("grasp_bowl", jax.random.PRNGKey(0), quick=True)


def test_theta0_files(tmp_path, monkeypatch):
    for name in ("grasp_box", "grasp_mug"):   # the shipped files load with the right size
        theta, info = weights.load_theta0(name, 266_247)
        assert info["size"] == 266_247 and 0.0 < info["test_failure_rate"] < 1.0
    monkeypatch.setattr(weights, "WEIGHTS_DIR", tmp_path)
    with pytest.raises(weights.MissingWeightsError):
        make_grasp_task("grasp_box", render=CHEAP["box"])
    weights.save_theta0(weights.weights_path("grasp_box"), np.zeros(10, np.float32), {})
    with pytest.raises(ValueError, match="needs"):
        make_grasp_task("grasp_box", render=CHEAP["box"])
    with pytest.raises(ValueError):
        make_grasp_task("grasp_box", render=CHEAP["box"], theta0=np.zeros(7, np.float32))
    with pytest.raises(ValueError):
        make_grasp_task("grasp_box", render=gs.render_config("box", width=8, height=8), theta0=THETA)
