"""The shared policy networks and the bicycle / LQR model: sizes, shapes, known answers."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs.policies import ParamLayout, make_cnn_policy, make_mlp, make_unet
from envs.priors import block_mean_gaussian_logpdf
from envs.vehicles import Bicycle, bicycle_step, dlqr, linear_interpolate, linearised, lqr_gain
from envs.weights import load_theta0, save_theta0

DRIVING = ((32, 32, 4), [(32, 6, 1), (32, 6, 1), (1, 6, 1)], 1, [32, 32], 2)
DRONE = ((32, 32, 4), [(32, 7, 1)] * 2 + [(1, 7, 1)], 5, [64] * 4, 2)


def test_paper_parameter_counts():
    # spec 3.5 / 3.6 / 3.7: driving actor 53,123, drone 83,619, affordance U-Net 266,247
    assert make_cnn_policy(*DRIVING).size == 53_123
    assert make_cnn_policy(*DRONE).size == 83_619
    assert make_unet().size == 266_247


def test_layout_round_trip_and_errors():
    layout = ParamLayout((("a", (2, 3)), ("b", (4,))))
    flat = jnp.arange(10.0)
    parts = layout.unflatten(flat)
    assert parts["a"].shape == (2, 3) and float(parts["b"][0]) == 6.0
    np.testing.assert_array_equal(layout.flatten(parts), flat)
    assert layout.unflatten(jnp.ones((5, 10)))["a"].shape == (5, 2, 3)
    with pytest.raises(ValueError, match="layout wants 10"):
        layout.unflatten(jnp.ones(9))
    with pytest.raises(KeyError, match="'b' missing"):
        layout.flatten({"a": parts["a"]})


def test_unflatten_reverse_pass_is_one_concatenation_with_the_slices_gradient():
    # the custom reverse pass of envs.policies.layout.split_flat: the same floats as JAX's own
    # transpose of the slices (pads added up), batched and not, in one concatenation
    layout = ParamLayout((("a", (2, 3)), ("b", (4,)), ("c", (5,)), ("d", (1,))))

    def loss(flat, unflatten):
        p = unflatten(flat)
        return jnp.sum(jnp.sin(p["a"]) * 3.0) + jnp.sum(p["b"] ** 2) + jnp.sum(p["d"])  # "c" unused

    def by_slices(flat):
        lead = flat.shape[:-1]
        return {n: flat[..., o:o + k].reshape(lead + s)
                for (n, s), o, k in zip(layout.entries, layout.offsets, layout.sizes)}

    flat = jax.random.normal(jax.random.PRNGKey(3), (16,))
    direct = lambda u: lambda x: loss(x, u)  # noqa: E731  (a leading batch axis is kept, too)
    mapped = lambda u: lambda x: jnp.sum(jax.vmap(lambda r: loss(r, u))(x))  # noqa: E731
    for f, total in ((flat, direct), (jnp.stack([flat, 2.0 * flat]), direct),
                     (jnp.stack([flat, 2.0 * flat]), mapped)):
        got = jax.jit(jax.grad(total(layout.unflatten)))(f)
        want = jax.jit(jax.grad(total(by_slices)))(f)
        np.testing.assert_array_equal(got, want)
        assert not np.any(np.asarray(got)[..., 10:15])  # the unused entry's gradient is zero
    backward = str(jax.make_jaxpr(jax.grad(lambda x: loss(x, layout.unflatten)))(flat))
    assert backward.count("concatenate") == 1 and " pad" not in backward
    # JAX's own transpose: one zero-padded full-length vector per used piece
    assert str(jax.make_jaxpr(jax.grad(lambda x: loss(x, by_slices)))(flat)).count(" pad") == 3
    host = layout.unflatten(np.arange(16.0, dtype=np.float32))  # exports: numpy in, numpy out
    assert isinstance(host["a"], np.ndarray) and float(host["d"][0]) == 15.0


def test_networks_run_batched_and_finite():
    net = make_cnn_policy((12, 12, 1), [(4, 3, 1), (1, 3, 1)], 2, [8], 2)
    flat = net.init(jax.random.PRNGKey(0))
    images = jax.random.uniform(jax.random.PRNGKey(1), (3, 12, 12, 1))
    out = jax.vmap(net.apply, in_axes=(None, 0, 0))(flat, images, jnp.ones((3, 2)))
    assert out.shape == (3, 2) and bool(jnp.all(jnp.isfinite(out)))
    mlp = make_mlp(3, [5], 1, "tanh")
    assert mlp.size == 3 * 5 + 5 + 5 + 1
    unet = make_unet()
    mask, head = unet.apply(unet.init(jax.random.PRNGKey(2)), jnp.ones((64, 64, 1)))
    assert mask.shape == (64, 64) and head.shape == (6,)
    assert bool(jnp.all((mask > 0) & (mask < 1)))


def test_block_mean_prior_peaks_at_theta0():
    layout = ParamLayout((("a", (3,)), ("b", (1,))))
    theta0 = jnp.array([1.0, 2.0, 3.0, 4.0])
    at0 = block_mean_gaussian_logpdf(theta0, theta0, layout)
    moved = block_mean_gaussian_logpdf(theta0.at[3].add(1.0), theta0, layout)
    np.testing.assert_allclose(at0, -0.5 * np.log(2 * np.pi), rtol=1e-6)
    np.testing.assert_allclose(at0 - moved, 0.5 * 0.5, rtol=1e-5)  # block b's mean, halved


def test_prior_weight_one_over_s_squared_is_the_research_dp_logprior_scale_s():
    # repair.prior_weight w on the scale-1 block-mean prior differs from scale s = w^-1/2 by a
    # constant only, so MH ratios and gradients are the research code's dp_logprior_scale = s
    layout = ParamLayout((("a", (3,)), ("b", (1,))))
    theta0 = jnp.array([1.0, 2.0, 3.0, 4.0])
    thetas = theta0 + 0.3 * jax.random.normal(jax.random.PRNGKey(0), (5, 4))
    s = 0.1  # float32: theta - theta0 large enough that the scale-1 differences are not rounding

    def relative(scale):  # log-density at each theta minus its value at theta0
        logpdf = jax.vmap(lambda th: block_mean_gaussian_logpdf(th, theta0, layout, scale))
        return np.asarray(logpdf(thetas) - logpdf(theta0[None])[0])

    np.testing.assert_allclose(relative(s), relative(1.0) / s**2, rtol=1e-4)
    assert np.min(-relative(s)) > 1.0  # the thetas sit well inside the prior's slope


def test_bicycle_straight_line_and_clipping():
    car = Bicycle()
    s = jnp.array([0.0, 0.0, 0.0, 10.0])
    s1 = bicycle_step(car, s, jnp.array([5.0, 0.0]))  # accel clipped to 2
    np.testing.assert_allclose(s1, [1.0, 0.0, 0.0, 10.2], rtol=1e-6)
    turn = bicycle_step(car, s, jnp.array([0.0, 1.0]))  # steer clipped to 0.1
    np.testing.assert_allclose(turn[2], 10.0 * np.tan(0.1) * 0.1, rtol=1e-6)


def test_dlqr_solves_the_riccati_equation_and_stabilises():
    a, b = linearised(Bicycle(), 0.0, 8.5)
    k = dlqr(a, b, np.eye(4), np.eye(2))
    closed = a - b @ k
    assert np.max(np.abs(np.linalg.eigvals(closed))) < 1.0
    np.testing.assert_allclose(lqr_gain(Bicycle(), 0.0, 8.5), k)
    # scalar case with the closed-form Riccati solution: a = b = q = r = 1 -> p = (1 + sqrt 5) / 2
    p = (1 + np.sqrt(5)) / 2
    np.testing.assert_allclose(dlqr(np.eye(1), np.eye(1), np.eye(1), np.eye(1)), [[p / (1 + p)]])


def test_linear_interpolate_ends_and_middle():
    pts = jnp.array([[0.0, 0.0], [10.0, 0.0], [10.0, 4.0]])
    np.testing.assert_allclose(linear_interpolate(pts, 0.0), [0, 0])
    np.testing.assert_allclose(linear_interpolate(pts, 0.75), [10, 2])
    np.testing.assert_allclose(linear_interpolate(pts, 1.5), [10, 4])


def test_weights_file_round_trip_and_errors(tmp_path):
    path = save_theta0(tmp_path / "t.npz", np.arange(4.0), {"method": "test"})
    import envs.weights as w
    old = w.WEIGHTS_DIR
    try:
        w.WEIGHTS_DIR = tmp_path
        theta, info = load_theta0("t", 4)
        assert info == {"method": "test"} and theta.dtype == np.float32
        with pytest.raises(ValueError, match=r"needs \(5,\)"):
            load_theta0("t", 5)
        with pytest.raises(FileNotFoundError, match="make pretrain TASK=nope"):
            load_theta0("nope", 4)
    finally:
        w.WEIGHTS_DIR = old
    assert path.is_file()


def test_behaviour_cloning_recovers_a_linear_expert():
    """fit_actions on labels of a known linear policy: Adam drives the scaled MSE to ~0 and the
    weights to the expert's; every epoch uses full minibatches only (10 of 8 -> 1 step)."""
    import optax

    from envs.policies.behaviour_cloning import fit_actions

    x = jax.random.normal(jax.random.PRNGKey(8), (256, 3))
    w_true = jnp.asarray([[1.0, -0.5], [0.3, 0.2], [-2.0, 0.05]])
    y = x @ w_true
    opt = optax.adam(0.05)
    w0 = jnp.zeros((3, 2))
    keys = [jax.random.PRNGKey(100 + e) for e in range(60)]
    w, _, losses = fit_actions(lambda w, xs: xs @ w, w0, opt, opt.init(w0), (x, y), (2.0, 0.1),
                               keys, batch=32)
    assert len(losses) == 60 and all(len(e) == 8 for e in losses)
    assert np.mean(losses[-1]) < 1e-4 < np.mean(losses[0])
    np.testing.assert_allclose(w, w_true, atol=5e-3)
    _, _, short = fit_actions(lambda w, xs: xs @ w, w0, opt, opt.init(w0), (x[:10], y[:10]),
                              (2.0, 0.1), keys[:1], batch=8)
    assert [len(e) for e in short] == [1]
