"""The shared policy networks and the bicycle / LQR model: sizes, shapes, known answers."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs.policies import ParamLayout, conv2d, conv_transpose2d, make_cnn_policy, make_mlp, make_unet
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


def test_conv_matches_direct_sum():
    x = jax.random.normal(jax.random.PRNGKey(0), (5, 6, 2))
    w = jax.random.normal(jax.random.PRNGKey(1), (3, 3, 2, 4))
    b = jnp.arange(4.0)
    y = conv2d(x, w, b, stride=2)
    assert y.shape == (2, 2, 4)
    direct = jnp.einsum("ijc,ijco->o", x[2:5, 2:5], w) + b  # output pixel (1, 1)
    np.testing.assert_allclose(y[1, 1], direct, rtol=1e-5)


def _assert_same_scan_gradients(ours, xla, x, w, probe):
    """value_and_grad w.r.t. (x, w) of sum_t <tanh(conv(x_t, w)), probe_t> over a scan, with
    conv = ours and conv = xla: equal values and gradients."""
    def value_and_grads(conv):
        def f(x, w):
            def step(acc, xp):
                return acc + jnp.sum(jnp.tanh(conv(xp[0], w)) * xp[1]), None
            return jax.lax.scan(step, 0.0, (x, probe))[0]
        return jax.jit(jax.value_and_grad(f, argnums=(0, 1)))(x, w)

    got, want = value_and_grads(ours), value_and_grads(xla)
    np.testing.assert_allclose(got[0], want[0], rtol=1e-5)
    for g, expected in zip(got[1], want[1]):
        np.testing.assert_allclose(g, expected, rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize("stride,shape", [(1, (9, 8, 3)), (2, (11, 10, 2))])
def test_conv_gradient_by_patches_equals_xlas(stride, shape):
    """conv2d's custom reverse pass (a patch matrix product) against XLA's own conv gradient,
    batched and inside a scan as the tasks use it."""
    from envs.policies.nets import _conv_by_xla

    x = jax.random.normal(jax.random.PRNGKey(5), (3,) + shape)
    w = jax.random.normal(jax.random.PRNGKey(6), (3, 3, shape[2], 4))
    probe = jax.random.normal(jax.random.PRNGKey(7), (3,) + conv2d(x[0], w, 0.0, stride).shape)
    _assert_same_scan_gradients(lambda a, b: conv2d(a, b, jnp.zeros(4), stride),
                                lambda a, b: _conv_by_xla(a, b, stride), x, w, probe)


@pytest.mark.parametrize("stride,shape,kernel", [(1, (9, 8, 3), 3), (2, (29, 29, 2), 7),
                                                 (3, (10, 13, 1), 4)])
def test_gathered_patches_equal_the_sliced_ones_bit_for_bit(stride, shape, kernel):
    """The reverse passes' one-gather patch matrix holds exactly the floats of the k*k slices
    (so the gradients did not change with it), in HWIO order, batched too."""
    from envs.policies.nets import _conv_out, _patches, _sliced_patches

    x = jax.random.normal(jax.random.PRNGKey(14), (2,) + shape)
    ho, wo = _conv_out(shape[0], kernel, stride), _conv_out(shape[1], kernel, stride)
    gathered, sliced = (jax.jit(jax.vmap(lambda a, f=f: f(a, kernel, stride, ho, wo)))(x)
                        for f in (_patches, _sliced_patches))
    assert gathered.shape == (2, ho, wo, kernel * kernel * shape[2])
    np.testing.assert_array_equal(gathered, sliced)
    patch = x[0, stride:stride + kernel, :kernel].reshape(-1)  # output pixel (1, 0): rows s..s+k-1
    np.testing.assert_array_equal(gathered[0, 1, 0], patch)


@pytest.mark.parametrize("stride,shape,kernel", [(1, (9, 8, 3), 3), (2, (64, 64, 1), 7), (2, (29, 29, 2), 7),
                                                 (3, (10, 13, 1), 4), (2, (12, 11, 2), 4)])
def test_patch_cotangents_placed_by_phase_equal_jaxs_transpose_bit_for_bit(stride, shape, kernel):
    """The conv's dx (patch cotangents added into place phase by phase) holds exactly the floats of
    JAX's transpose of the k*k slices, uncovered edge rows zero, batched too."""
    from envs.policies.nets import _conv_out, _patch_cotangents_to_image, _sliced_patches

    ho, wo = _conv_out(shape[0], kernel, stride), _conv_out(shape[1], kernel, stride)
    x = jnp.zeros(shape)
    ct = jax.random.normal(jax.random.PRNGKey(15), (2, ho, wo, kernel * kernel * shape[2]))
    by_jax = jax.jit(jax.vmap(lambda g: jax.vjp(
        lambda a: _sliced_patches(a, kernel, stride, ho, wo), x)[1](g)[0]))(ct)
    placed = jax.jit(jax.vmap(lambda g: _patch_cotangents_to_image(
        g.reshape(ho * wo, -1), shape, kernel, stride, ho, wo)))(ct)
    assert placed.shape == (2,) + shape
    np.testing.assert_array_equal(placed, by_jax)
    assert float(jnp.max(jnp.abs(placed[0, 0]))) > 0  # the first row is covered


@pytest.mark.parametrize("stride,shape", [(1, (4, 5, 3)), (2, (5, 4, 2))])
def test_conv_transpose_gradient_by_hand_equals_xlas(stride, shape):
    """conv_transpose2d's hand-written reverse pass against XLA's own gradient of the transposed
    convolution, batched and inside a scan, on a non-square input with Cin != Cout."""
    from envs.policies.nets import _conv_transpose_by_xla

    x = jax.random.normal(jax.random.PRNGKey(8), (3,) + shape)
    w = jax.random.normal(jax.random.PRNGKey(9), (5, 5, shape[2], 4))
    out_shape = _conv_transpose_by_xla(x[0], w, stride).shape
    probe = jax.random.normal(jax.random.PRNGKey(10), (3,) + out_shape)
    _assert_same_scan_gradients(lambda a, b: conv_transpose2d(a, b, jnp.zeros(4), stride),
                                lambda a, b: _conv_transpose_by_xla(a, b, stride), x, w, probe)


@pytest.mark.parametrize("stride,shape,kernel", [(1, (4, 5, 3), 3), (2, (3, 3, 2), 7), (2, (5, 4, 2), 4),
                                                 (3, (4, 3, 2), 5)])
def test_conv_transpose_by_matmul_equals_xlas(stride, shape, kernel):
    """The matmul-and-placement forward of a transposed conv against XLA's, values and gradients
    (the hand-written reverse pass is shared), odd and even kernels, strides 1-3, non-square."""
    x = jax.random.normal(jax.random.PRNGKey(11), shape)
    w = jax.random.normal(jax.random.PRNGKey(12), (kernel, kernel, shape[2], 4))
    by_xla, by_matmul = (lambda a, b, f=f: conv_transpose2d(a, b, jnp.zeros(4), stride, 1, f)
                         for f in ("xla", "matmul"))
    np.testing.assert_allclose(by_matmul(x, w), by_xla(x, w), rtol=1e-5, atol=1e-5)
    probe = jax.random.normal(jax.random.PRNGKey(13), by_xla(x, w).shape)
    grads = [jax.grad(lambda a, b, f=f: jnp.sum(f(a, b) * probe), argnums=(0, 1))(x, w)
             for f in (by_xla, by_matmul)]
    for a, b in zip(*grads):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-5)


def test_weight_grad_forms_agree_and_are_validated():
    """conv2d's two weight-gradient products are the same gradient to round-off (batched, inside a
    scan), and the U-Net's encoders use the chosen one; unknown choices name the options."""
    from envs.policies.nets import _conv_by_xla

    x = jax.random.normal(jax.random.PRNGKey(16), (3, 11, 10, 2))
    w = jax.random.normal(jax.random.PRNGKey(17), (3, 3, 2, 4))
    probe = jax.random.normal(jax.random.PRNGKey(18), (3,) + conv2d(x[0], w, 0.0, 2).shape)
    _assert_same_scan_gradients(lambda a, b: conv2d(a, b, jnp.zeros(4), 2, "g_t_patches"),
                                lambda a, b: _conv_by_xla(a, b, 2), x, w, probe)
    image = jax.random.uniform(jax.random.PRNGKey(19), (64, 64, 1))
    nets = {form: make_unet(encoder_weight_grad=form) for form in ("patches_t_g", "g_t_patches")}
    flat = nets["patches_t_g"].init(jax.random.PRNGKey(20))
    grads = {form: jax.grad(lambda th, im, n=n: jnp.sum(n.apply(th, im)[0] ** 2), argnums=(0, 1))(flat, image)
             for form, n in nets.items()}
    for a, b in zip(grads["patches_t_g"], grads["g_t_patches"]):
        np.testing.assert_allclose(a, b, rtol=2e-5, atol=1e-7)
    hlo = jax.jit(jax.grad(lambda th: jnp.sum(nets["g_t_patches"].apply(th, image)[0]))).lower(flat).as_text()
    assert hlo.count("optimization_barrier") == 3  # one per encoder
    assert make_unet().info["encoder_weight_grad"] == "g_t_patches"
    with pytest.raises(ValueError, match="allowed"):
        conv2d(x[0], w, jnp.zeros(4), 2, "dw_by_fft")
    with pytest.raises(ValueError, match="encoder_weight_grad.*allowed"):
        make_unet(encoder_weight_grad="nope")


def test_unet_layer_impls_agree_and_are_validated():
    """The U-Net with its decoder choices is the same function, value and gradient, as with
    XLA's implementation everywhere; unknown choices are errors naming the options."""
    from envs.policies.nets import UNET_LAYER_IMPLS_XLA

    now, before = make_unet(), make_unet(layer_impls=UNET_LAYER_IMPLS_XLA)
    flat = now.init(jax.random.PRNGKey(3))
    image = jax.random.uniform(jax.random.PRNGKey(4), (64, 64, 1))

    def loss(net):
        return lambda th, im: jnp.sum(net.apply(th, im)[0] ** 2) + jnp.sum(net.apply(th, im)[1])

    for a, b in zip(jax.value_and_grad(loss(now), argnums=(0, 1))(flat, image),
                    jax.value_and_grad(loss(before), argnums=(0, 1))(flat, image)):
        for u, v in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)):
            np.testing.assert_allclose(u, v, rtol=2e-5, atol=1e-6)
    with pytest.raises(ValueError, match="allowed"):
        make_unet(layer_impls=dict(UNET_LAYER_IMPLS_XLA, dec0="fft")).apply(flat, image)
    with pytest.raises(ValueError, match="need"):
        make_unet(layer_impls={"dec0": "xla"})


def test_conv_transpose_size_rule_and_adjoint():
    # PyTorch: out = (in - 1) s + k + output_padding; conv_transpose is the adjoint of conv
    x = jax.random.normal(jax.random.PRNGKey(2), (3, 3, 2))
    w = jax.random.normal(jax.random.PRNGKey(3), (7, 7, 2, 1))
    assert conv_transpose2d(x, w, jnp.zeros(1), 2, 1).shape == (12, 12, 1)
    big = jax.random.normal(jax.random.PRNGKey(4), (11, 11, 1))
    lhs = jnp.sum(conv_transpose2d(x, w, jnp.zeros(1), 2) * big)
    wt = jnp.swapaxes(w, 2, 3)[::-1, ::-1]  # conv with the flipped kernel is the adjoint
    rhs = jnp.sum(x * conv2d(big, wt, jnp.zeros(2), 2))
    np.testing.assert_allclose(lhs, rhs, rtol=1e-4)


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
