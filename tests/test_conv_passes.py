"""envs.policies.conv_passes: the hand-written reverse passes against XLA's ops and JAX's autodiff,
the shape rules that pick each pass's form, and the $RADIUM_CONV_PASSES switch."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs.policies import conv_passes as cp
from envs.policies import conv2d, conv_transpose2d, make_cnn_policy, make_unet
from envs.policies.nets import _conv_out


@pytest.fixture(autouse=True)
def default_passes(monkeypatch):
    """The hand-written passes, whatever the environment that runs the tests says."""
    monkeypatch.setenv(cp.PASSES_ENV, "xla_cpu")


def _sliced_patches(x, k, stride, ho, wo):
    """The reference patch matrix: k*k strided slices, concatenated (HWIO's order)."""
    cols = [x[di:di + stride * (ho - 1) + 1:stride, dj:dj + stride * (wo - 1) + 1:stride, :]
            for di in range(k) for dj in range(k)]
    return jnp.concatenate(cols, axis=-1)


def _assert_same_scan_gradients(ours, xla, x, w, probe):
    """value_and_grad w.r.t. (x, w) of sum_t <tanh(conv(x_t, w)), probe_t> over a scan, with
    conv = ours and conv = xla: equal values and gradients to round-off."""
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


def test_conv_matches_direct_sum():
    x = jax.random.normal(jax.random.PRNGKey(0), (5, 6, 2))
    w = jax.random.normal(jax.random.PRNGKey(1), (3, 3, 2, 4))
    b = jnp.arange(4.0)
    y = conv2d(x, w, b, stride=2)
    assert y.shape == (2, 2, 4)
    direct = jnp.einsum("ijc,ijco->o", x[2:5, 2:5], w) + b  # output pixel (1, 1)
    np.testing.assert_allclose(y[1, 1], direct, rtol=1e-5)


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


@pytest.mark.parametrize("stride,shape", [(1, (9, 8, 3)), (2, (11, 10, 2))])
def test_conv_gradient_by_patches_equals_xlas(stride, shape):
    """conv2d's reverse pass (stride 1: patches^T g; strided: (g^T patches)^T) against XLA's own
    conv gradient, batched and inside a scan as the tasks use it."""
    x = jax.random.normal(jax.random.PRNGKey(5), (3,) + shape)
    w = jax.random.normal(jax.random.PRNGKey(6), (3, 3, shape[2], 4))
    probe = jax.random.normal(jax.random.PRNGKey(7), (3,) + conv2d(x[0], w, 0.0, stride).shape)
    _assert_same_scan_gradients(lambda a, b: conv2d(a, b, jnp.zeros(4), stride),
                                lambda a, b: cp._conv_by_xla(a, b, stride), x, w, probe)


@pytest.mark.parametrize("stride,shape,kernel", [(1, (9, 8, 3), 3), (2, (29, 29, 2), 7),
                                                 (3, (10, 13, 1), 4)])
def test_gathered_patches_equal_the_sliced_ones_bit_for_bit(stride, shape, kernel):
    """The reverse passes' one-gather patch matrix holds exactly the floats of the k*k slices
    (so the gradients did not change with it), in HWIO order, batched too."""
    x = jax.random.normal(jax.random.PRNGKey(14), (2,) + shape)
    ho, wo = _conv_out(shape[0], kernel, stride), _conv_out(shape[1], kernel, stride)
    gathered, sliced = (jax.jit(jax.vmap(lambda a, f=f: f(a, kernel, stride, ho, wo)))(x)
                        for f in (cp._patches, _sliced_patches))
    assert gathered.shape == (2, ho, wo, kernel * kernel * shape[2])
    np.testing.assert_array_equal(gathered, sliced)
    patch = x[0, stride:stride + kernel, :kernel].reshape(-1)  # output pixel (1, 0): rows s..s+k-1
    np.testing.assert_array_equal(gathered[0, 1, 0], patch)


@pytest.mark.parametrize("stride,shape,kernel", [(1, (9, 8, 3), 3), (2, (64, 64, 1), 7), (2, (29, 29, 2), 7),
                                                 (3, (10, 13, 1), 4), (2, (12, 11, 2), 4)])
def test_patch_cotangents_placed_by_phase_equal_jaxs_transpose_bit_for_bit(stride, shape, kernel):
    """The conv's dx (patch cotangents added into place phase by phase) holds exactly the floats of
    JAX's transpose of the k*k slices, uncovered edge rows zero, batched too."""
    ho, wo = _conv_out(shape[0], kernel, stride), _conv_out(shape[1], kernel, stride)
    x = jnp.zeros(shape)
    ct = jax.random.normal(jax.random.PRNGKey(15), (2, ho, wo, kernel * kernel * shape[2]))
    by_jax = jax.jit(jax.vmap(lambda g: jax.vjp(
        lambda a: _sliced_patches(a, kernel, stride, ho, wo), x)[1](g)[0]))(ct)
    placed = jax.jit(jax.vmap(lambda g: cp._patch_cotangents_to_image(
        g.reshape(ho * wo, -1), shape, kernel, stride, ho, wo)))(ct)
    assert placed.shape == (2,) + shape
    np.testing.assert_array_equal(placed, by_jax)
    assert float(jnp.max(jnp.abs(placed[0, 0]))) > 0  # the first row is covered


@pytest.mark.parametrize("stride,shape,cout", [(1, (4, 5, 3), 4), (2, (5, 4, 2), 4), (2, (6, 6, 4), 80)])
def test_conv_transpose_gradient_by_hand_equals_xlas(stride, shape, cout):
    """conv_transpose2d's hand-written reverse pass against XLA's own gradient of the transposed
    convolution, batched and inside a scan, non-square input, Cin != Cout; the last case's tap
    blocks (6 6 5 5 80 floats) are above the matmul limit, so its forward is XLA's."""
    x = jax.random.normal(jax.random.PRNGKey(8), (3,) + shape)
    w = jax.random.normal(jax.random.PRNGKey(9), (5, 5, shape[2], cout))
    out_shape = cp._conv_transpose_by_xla(x[0], w, stride).shape
    probe = jax.random.normal(jax.random.PRNGKey(10), (3,) + out_shape)
    _assert_same_scan_gradients(lambda a, b: conv_transpose2d(a, b, jnp.zeros(cout), stride),
                                lambda a, b: cp._conv_transpose_by_xla(a, b, stride), x, w, probe)


@pytest.mark.parametrize("stride,shape,kernel", [(1, (4, 5, 3), 3), (2, (3, 3, 2), 7), (2, (5, 4, 2), 4),
                                                 (3, (4, 3, 2), 5)])
def test_conv_transpose_by_matmul_equals_xlas(stride, shape, kernel):
    """The matmul-and-placement forward of a transposed conv against XLA's, values and JAX's
    gradients of both, odd and even kernels, strides 1-3, non-square."""
    x = jax.random.normal(jax.random.PRNGKey(11), shape)
    w = jax.random.normal(jax.random.PRNGKey(12), (kernel, kernel, shape[2], 4))
    by_xla = jax.jit(lambda a, b: cp._conv_transpose_by_xla(a, b, stride))
    by_matmul = jax.jit(lambda a, b: cp._conv_transpose_by_matmul(a, b, stride))
    np.testing.assert_allclose(by_matmul(x, w), by_xla(x, w), rtol=1e-5, atol=1e-5)
    probe = jax.random.normal(jax.random.PRNGKey(13), by_xla(x, w).shape)
    grads = [jax.jit(jax.grad(lambda a, b, f=f: jnp.sum(f(a, b) * probe), argnums=(0, 1)))(x, w)
             for f in (by_xla, by_matmul)]
    for a, b in zip(*grads):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-5)


def test_the_shape_rules_pick_the_measured_forms():
    """The U-Net's decoders run forward by matmul, XLA's, matmul (dec0, dec1, dec2) and its
    strided encoders form dw behind one optimization barrier each; stride-1 convs need none."""
    def has_conv(x_shape, w_shape):
        jaxpr = jax.make_jaxpr(lambda x, w: cp._transpose_forward(x, w, 2))(
            jnp.zeros(x_shape), jnp.zeros(w_shape))
        return "conv_general_dilated" in str(jaxpr)

    decoders = [((3, 3, 32), (7, 7, 32, 32)), ((12, 12, 64), (7, 7, 64, 32)), ((29, 29, 64), (7, 7, 64, 1))]
    assert [has_conv(*shapes) for shapes in decoders] == [False, True, False]
    unet = make_unet()
    flat, image = jnp.zeros(unet.size), jnp.zeros((64, 64, 1))
    hlo = jax.jit(jax.grad(lambda th: jnp.sum(unet.apply(th, image)[0]))).lower(flat).as_text()
    assert hlo.count("optimization_barrier") == 3  # one per encoder
    cnn = make_cnn_policy((12, 12, 1), [(4, 3, 1), (1, 3, 1)], 2, [8], 2)
    hlo = jax.jit(jax.grad(lambda th: jnp.sum(cnn.apply(th, jnp.zeros((12, 12, 1)), jnp.zeros(2))))).lower(
        jnp.zeros(cnn.size)).as_text()
    assert "optimization_barrier" not in hlo


def test_xla_switch_gives_xlas_own_ops_and_autodiff(monkeypatch):
    """RADIUM_CONV_PASSES=xla: conv2d and conv_transpose2d are XLA's ops differentiated by JAX
    (no custom reverse pass), bit for bit; the default traces the custom passes."""
    x = jax.random.normal(jax.random.PRNGKey(21), (7, 6, 2))
    w = jax.random.normal(jax.random.PRNGKey(22), (3, 3, 2, 4))
    b, b_t = jnp.arange(4.0), jnp.arange(2.0)

    def ours(a, k):
        y = conv2d(a, k, b, 2)
        return jnp.sum(jnp.tanh(conv_transpose2d(y, jnp.swapaxes(k, 2, 3), b_t, 2, 1)))

    def plain(a, k):
        y = jax.lax.conv_general_dilated(a[None], k, (2, 2), "VALID", dimension_numbers=cp._DIMS)[0] + b
        z = jax.lax.conv_transpose(y[None], jnp.swapaxes(k, 2, 3), (2, 2), "VALID",
                                   dimension_numbers=cp._DIMS)[0]
        return jnp.sum(jnp.tanh(jnp.pad(z, ((0, 1), (0, 1), (0, 0))) + b_t))

    # each trace a new function: JAX caches a trace by function, and the switch is read when tracing
    assert str(jax.make_jaxpr(lambda a, k: ours(a, k))(x, w)).count("custom_vjp") == 2
    monkeypatch.setenv(cp.PASSES_ENV, "xla")
    assert "custom_vjp" not in str(jax.make_jaxpr(lambda a, k: ours(a, k))(x, w))
    got = jax.jit(jax.value_and_grad(lambda a, k: ours(a, k), argnums=(0, 1)))(x, w)
    want = jax.jit(jax.value_and_grad(plain, argnums=(0, 1)))(x, w)
    for u, v in zip(jax.tree_util.tree_leaves(got), jax.tree_util.tree_leaves(want)):
        np.testing.assert_array_equal(u, v)


def test_switch_values_are_validated(monkeypatch):
    monkeypatch.delenv(cp.PASSES_ENV)
    assert cp.conv_passes() == "xla_cpu"
    monkeypatch.setenv(cp.PASSES_ENV, "gpu")
    with pytest.raises(ValueError, match=r"\$RADIUM_CONV_PASSES='gpu': allowed xla_cpu, xla"):
        conv2d(jnp.zeros((4, 4, 1)), jnp.zeros((3, 3, 1, 1)), jnp.zeros(1))


def test_unet_with_the_hand_written_passes_is_xlas_unet(monkeypatch):
    """The whole U-Net (skips, output padding, every decoder form) under both switch values: the
    same value and gradients to round-off."""
    unet = make_unet()
    flat = unet.init(jax.random.PRNGKey(3))
    image = jax.random.uniform(jax.random.PRNGKey(4), (64, 64, 1))

    def value_and_grads():
        def loss(th, im):
            mask, head = unet.apply(th, im)
            return jnp.sum(mask ** 2) + jnp.sum(head)
        return jax.jit(jax.value_and_grad(loss, argnums=(0, 1)))(flat, image)

    ours = value_and_grads()
    monkeypatch.setenv(cp.PASSES_ENV, "xla")
    for u, v in zip(jax.tree_util.tree_leaves(ours), jax.tree_util.tree_leaves(value_and_grads())):
        np.testing.assert_allclose(u, v, rtol=2e-5, atol=1e-6)
