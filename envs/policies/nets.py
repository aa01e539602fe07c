"""CNN driving / drone policies, MLPs and a U-Net affordance predictor over flat parameters.

Why: the vision tasks' policies (the paper's Sec. VI-B) in one place. A `Network` is a static layout plus
pure `init(key) -> flat` and `apply(flat, *inputs)` for ONE example (images HWC); vmap to batch.
Sizes reproduce the reference's: driving actor 53,123, drone 83,619, affordance U-Net 266,247.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from envs.policies.layout import ParamLayout

Array = jax.Array
ACTIVATIONS: dict[str, Callable] = {"relu": jax.nn.relu, "tanh": jnp.tanh, "elu": jax.nn.elu}
_DIMS = ("NHWC", "HWIO", "NHWC")


@dataclasses.dataclass(frozen=True)
class Network:
    """layout: where each weight lives in the flat vector; init(key) -> (layout.size,) float32;
    apply(flat, *inputs) -> output for one example; info: architecture facts for docs/exports."""

    layout: ParamLayout
    init: Callable
    apply: Callable
    info: dict = dataclasses.field(default_factory=dict, compare=False, hash=False)

    @property
    def size(self) -> int:
        return self.layout.size


def conv2d(x: Array, w: Array, b: Array, stride: int = 1, weight_grad: str = "patches_t_g") -> Array:
    """x: (H, W, Cin), w: (k, k, Cin, Cout), b: (Cout,) -> VALID convolution (H', W', Cout).
    weight_grad: how the reverse pass forms dw, one of WEIGHT_GRADS (the same sum to round-off)."""
    if weight_grad not in WEIGHT_GRADS:
        raise ValueError(f"conv2d weight_grad={weight_grad!r}: allowed {WEIGHT_GRADS}")
    return _conv_valid(x, w, stride, weight_grad) + b


# A conv's weight gradient from its (n, k*k*Cin) patches and (n, Cout) cotangent g:
# "patches_t_g": patches^T @ g, which XLA:CPU runs as one dot over both arrays' first axis;
# "g_t_patches": (g^T @ patches)^T, the product kept as it is written by an optimization barrier
# (XLA would fold the transpose back into the first form). The U-Net's encoders run the second:
# it is the faster there (benchmarks/results/weight_grad.json).
WEIGHT_GRADS = ("patches_t_g", "g_t_patches")


def _conv_by_xla(x: Array, w: Array, stride: int) -> Array:
    return jax.lax.conv_general_dilated(x[None], w, (stride, stride), "VALID",
                                        dimension_numbers=_DIMS)[0]


def _sliced_patches(x: Array, k: int, stride: int, ho: int, wo: int) -> Array:
    """x: (H, W, C) -> (ho, wo, k*k*C) patches as k*k strided slices, concatenated; patch index
    (di * k + dj) * C + c: HWIO's. The conv is patches @ w (k*k*Cin, Cout); the reverse pass
    builds its transposes (_patches, _patch_cotangents_to_image) without these slices."""
    cols = [x[di:di + stride * (ho - 1) + 1:stride, dj:dj + stride * (wo - 1) + 1:stride, :]
            for di in range(k) for dj in range(k)]
    return jnp.concatenate(cols, axis=-1)


def _patches(x: Array, k: int, stride: int, ho: int, wo: int) -> Array:
    """The floats of _sliced_patches as one gather, for the weight gradients' patch matrices.

    Why: XLA:CPU runs the k*k slices as k*k separate copies; the U-Net's value_and_grad alone
    ran 0.86-0.98x this way, bit for bit the same (benchmarks/results/patches.json)."""
    h, wd, c = x.shape
    rows = np.arange(ho)[:, None, None, None] * stride + np.arange(k)[None, None, :, None]
    cols = np.arange(wo)[None, :, None, None] * stride + np.arange(k)[None, None, None, :]
    pixel = jnp.asarray((rows * wd + cols).reshape(ho, wo, k * k), jnp.int32)
    return x.reshape(h * wd, c)[pixel].reshape(ho, wo, k * k * c)


@functools.partial(jax.custom_vjp, nondiff_argnums=(2, 3))
def _conv_valid(x: Array, w: Array, stride: int, weight_grad: str) -> Array:
    """XLA's convolution forward; its reverse pass through the patch matrix product instead.

    Why: XLA:CPU's transposed convolutions (the gradients of a conv) are slow inside a scan. For
    the highway CNN over a 60-step scan, value_and_grad took 2.0 s with them and 0.19 s this way
    (forward 0.048 s either way, all patches: 0.066 s; gradients equal to 1e-9)."""
    return _conv_by_xla(x, w, stride)


def _conv_valid_fwd(x, w, stride, weight_grad):
    return _conv_by_xla(x, w, stride), (x, w)


def _conv_valid_bwd(stride, weight_grad, residuals, cotangent):
    """dx: the patch cotangents g @ w^T added into place phase by phase; dw from the gathered patches."""
    x, w = residuals
    k, cin, cout = w.shape[0], w.shape[2], w.shape[3]
    ho, wo = cotangent.shape[0], cotangent.shape[1]
    g = cotangent.reshape(ho * wo, cout)
    dx = _patch_cotangents_to_image(g @ w.reshape(k * k * cin, cout).T, x.shape, k, stride, ho, wo)
    cols = _patches(x, k, stride, ho, wo)
    if weight_grad == "g_t_patches":
        dw = jax.lax.optimization_barrier(g.T @ cols.reshape(ho * wo, -1)).T.reshape(w.shape)
    else:
        dw = jax.vjp(lambda b: cols @ b.reshape(k * k * cin, -1), w)[1](cotangent)[0]
    return dx, dw


def _patch_cotangents_to_image(patch_ct: Array, x_shape: tuple, k: int, stride: int, ho: int,
                               wo: int) -> Array:
    """patch_ct: (ho wo, k k C), the cotangent of _sliced_patches' output -> its input's (H, W, C).

    Why: JAX's own transpose pads each of the k*k slices to the full image and adds them up; added
    into place one output phase at a time (1/stride^2 of the pixels each), the floats are the same,
    summed in the same order (the last tap first, as reverse mode adds them), with fewer copies."""
    h, wd, c = x_shape
    placed = _place_taps(patch_ct.reshape(ho, wo, k, k, c), stride, last_tap_first=True)
    return jnp.pad(placed, ((0, h - placed.shape[0]), (0, wd - placed.shape[1]), (0, 0)))


_conv_valid.defvjp(_conv_valid_fwd, _conv_valid_bwd)


def conv_transpose2d(x: Array, w: Array, b: Array, stride: int, output_padding: int = 0,
                     forward: str = "xla") -> Array:
    """x: (H, W, Cin), w: (k, k, Cin, Cout) -> ((H-1) s + k + p, ..., Cout), PyTorch's size rule
    (the `output_padding` rows and columns at the far edge get the bias only, as in PyTorch).
    forward: "xla" (XLA's transposed convolution) or "matmul" (one matrix product + placement)."""
    _check_transpose_forward("conv_transpose2d forward", forward)
    y = _conv_transpose_valid(x, w, stride, forward)
    if output_padding:
        y = jnp.pad(y, ((0, output_padding), (0, output_padding), (0, 0)))
    return y + b


def _conv_transpose_by_xla(x: Array, w: Array, stride: int) -> Array:
    return jax.lax.conv_transpose(x[None], w, (stride, stride), "VALID", dimension_numbers=_DIMS)[0]


def _conv_transpose_by_matmul(x: Array, w: Array, stride: int) -> Array:
    """The same transposed convolution as one (H W, Cin) @ (Cin, k k Cout) product, whose k*k tap
    blocks are then added into place one output phase at a time: out[s a + r] = sum_q Y[a - q, s q + r].

    Why: XLA:CPU runs a transposed convolution over the stride-dilated input, mostly on zeros; for
    the U-Net's 3 x 3 -> 11 x 11 and 29 x 29 -> 63 x 63 layers one matmul is the faster, for the
    12 x 12 x 64 -> 29 x 29 layer XLA's (benchmarks/results/unet_impls.json)."""
    k, cin, cout = w.shape[0], w.shape[2], w.shape[3]
    h, wd = x.shape[0], x.shape[1]
    taps = jnp.transpose(w[::-1, ::-1], (2, 0, 1, 3)).reshape(cin, k * k * cout)  # y[s i + d] += x[i] w[k-1-d]
    return _place_taps((x.reshape(h * wd, cin) @ taps).reshape(h, wd, k, k, cout), stride)


def _place_taps(y: Array, stride: int, last_tap_first: bool = False) -> Array:
    """y: (h, w, k, k, C) tap blocks -> out: ((h-1) s + k, (w-1) s + k, C), out[s i + d] += y[i, d],
    built one output phase r at a time: out[s a + r] = sum_q y[a - q, s q + r]. Taps are added
    in (d_row, d_col) order, or reversed with last_tap_first, each phase starting from zeros."""
    h, wd, k, c = y.shape[0], y.shape[1], y.shape[2], y.shape[4]
    out_h, out_w = (h - 1) * stride + k, (wd - 1) * stride + k
    rows_a, cols_b = -(-out_h // stride), -(-out_w // stride)  # rows and columns of one phase
    phase_rows = []
    for ri in range(stride):
        phase_cols = []
        for rj in range(stride):
            taps = [(qi, qj) for qi in range(-(-(k - ri) // stride)) for qj in range(-(-(k - rj) // stride))]
            acc = jnp.zeros((rows_a, cols_b, c), y.dtype)
            for qi, qj in (taps[::-1] if last_tap_first else taps):
                acc = acc + jnp.pad(y[:, :, stride * qi + ri, stride * qj + rj],
                                    ((qi, rows_a - h - qi), (qj, cols_b - wd - qj), (0, 0)))
            phase_cols.append(acc)
        phase_rows.append(jnp.stack(phase_cols, axis=2))  # (rows_a, cols_b, stride, C)
    out = jnp.stack(phase_rows, axis=1)  # (rows_a, stride, cols_b, stride, C)
    return out.reshape(rows_a * stride, cols_b * stride, c)[:out_h, :out_w]


_TRANSPOSE_FORWARDS = {"xla": _conv_transpose_by_xla, "matmul": _conv_transpose_by_matmul}


def _check_transpose_forward(field: str, forward: str) -> None:
    if forward not in _TRANSPOSE_FORWARDS:
        raise ValueError(f"{field}={forward!r}: allowed {tuple(_TRANSPOSE_FORWARDS)}")


@functools.partial(jax.custom_vjp, nondiff_argnums=(2, 3))
def _conv_transpose_valid(x: Array, w: Array, stride: int, forward: str) -> Array:
    """A transposed convolution forward (XLA's or one matmul); its reverse pass by hand (a conv and a matmul).

    Why: XLA:CPU differentiates a transposed convolution through slow dilated convolutions; a
    convolution and a matmul do the same reverse pass without the stride's zeros."""
    return _TRANSPOSE_FORWARDS[forward](x, w, stride)


def _conv_transpose_valid_fwd(x, w, stride, forward):
    return _TRANSPOSE_FORWARDS[forward](x, w, stride), (x, w)


def _conv_transpose_valid_bwd(stride, forward, residuals, cotangent):
    """y[s i + d] += x[i] @ w[k-1-d]: dx is the strided conv of the cotangent with the flipped,
    in/out-swapped kernel; dw[k-1-d] = sum_i x[i]^T g[s i + d] over the cotangent's patches."""
    x, w = residuals
    k, (h, wd, cin) = w.shape[0], x.shape
    flipped = w[::-1, ::-1]
    dx = _conv_by_xla(cotangent, jnp.swapaxes(flipped, 2, 3), stride)
    cols = _patches(cotangent, k, stride, h, wd)  # (h, wd, k*k*Cout)
    d_flipped = (x.reshape(h * wd, cin).T @ cols.reshape(h * wd, -1)).reshape(cin, k, k, -1)
    return dx, jnp.transpose(d_flipped, (1, 2, 0, 3))[::-1, ::-1]


_conv_transpose_valid.defvjp(_conv_transpose_valid_fwd, _conv_transpose_valid_bwd)


def _uniform_init(key, shape, fan_in: int) -> Array:
    """U(-1/sqrt(fan_in), 1/sqrt(fan_in)): the PyTorch / equinox default for weights and biases."""
    bound = 1.0 / jnp.sqrt(jnp.float32(fan_in))
    return jax.random.uniform(key, shape, jnp.float32, -bound, bound)


def _init_from(layout: ParamLayout, fan_ins: dict[str, int]) -> Callable:
    def init(key) -> Array:
        keys = jax.random.split(key, len(layout.entries))
        params = {name: _uniform_init(k, shape, fan_ins[name])
                  for k, (name, shape) in zip(keys, layout.entries)}
        return layout.flatten(params)
    return init


def _dense_entries(prefix: str, sizes: Sequence[int]):
    entries, fan = [], {}
    for i, (n_in, n_out) in enumerate(zip(sizes[:-1], sizes[1:])):
        entries += [(f"{prefix}{i}/w", (n_in, n_out)), (f"{prefix}{i}/b", (n_out,))]
        fan[f"{prefix}{i}/w"] = fan[f"{prefix}{i}/b"] = n_in
    return entries, fan


def _dense_apply(p: dict, prefix: str, n_layers: int, x: Array, act: Callable,
                 final: Callable | None = None) -> Array:
    for i in range(n_layers):
        x = x @ p[f"{prefix}{i}/w"] + p[f"{prefix}{i}/b"]
        if i < n_layers - 1:
            x = act(x)
    return final(x) if final is not None else x


def make_mlp(in_dim: int, widths: Sequence[int], out_dim: int, activation: str = "relu") -> Network:
    """Fully connected in_dim -> widths... -> out_dim (activation between layers, linear output).
    apply(flat, x: (in_dim,)) -> (out_dim,)."""
    act = ACTIVATIONS[activation]
    sizes = [in_dim, *widths, out_dim]
    entries, fan = _dense_entries("dense", sizes)
    layout = ParamLayout(tuple(entries))

    def apply(flat, x):
        return _dense_apply(layout.unflatten(flat), "dense", len(sizes) - 1, x, act)

    return Network(layout, _init_from(layout, fan), apply,
                   {"kind": "mlp", "sizes": sizes, "activation": activation})


def _conv_out(n: int, kernel: int, stride: int) -> int:
    return (n - kernel) // stride + 1


def make_cnn_policy(image_shape: tuple[int, int, int], convs: Sequence[tuple[int, int, int]],
                    extra_dim: int, widths: Sequence[int], out_dim: int,
                    activation: str = "relu") -> Network:
    """Convs (channels, kernel, stride) with ReLU on the image (H, W, C), flattened, concatenated
    with `extra_dim` state inputs, then an MLP -> out_dim (linear). apply(flat, image, extra).

    Paper sizes: driving ((32, 32, 4), [(32, 6, 1), (32, 6, 1), (1, 6, 1)], 1, [32, 32], 2) = 53,123
    parameters; drone ((32, 32, 4), [(32, 7, 1)] * 2 + [(1, 7, 1)], 5, [64] * 4, 2) = 83,619."""
    h, w, c = image_shape
    entries, fan = [], {}
    for i, (ch, k, s) in enumerate(convs):
        entries += [(f"conv{i}/w", (k, k, c, ch)), (f"conv{i}/b", (ch,))]
        fan[f"conv{i}/w"] = fan[f"conv{i}/b"] = k * k * c
        h, w, c = _conv_out(h, k, s), _conv_out(w, k, s), ch
        if h <= 0 or w <= 0:
            raise ValueError(f"conv {i} (kernel {k}, stride {s}) leaves no pixels of {image_shape}")
    embedding = h * w * c
    mlp_sizes = [embedding + extra_dim, *widths, out_dim]
    dense, dense_fan = _dense_entries("dense", mlp_sizes)
    layout = ParamLayout(tuple(entries + dense))
    fan.update(dense_fan)
    act = ACTIVATIONS[activation]

    def apply(flat, image, extra):
        p = layout.unflatten(flat)
        x = image
        for i, (_, _, s) in enumerate(convs):
            x = jax.nn.relu(conv2d(x, p[f"conv{i}/w"], p[f"conv{i}/b"], s))
        x = jnp.concatenate([x.reshape(-1), jnp.atleast_1d(extra)])
        return _dense_apply(p, "dense", len(mlp_sizes) - 1, x, act)

    return Network(layout, _init_from(layout, fan), apply,
                   {"kind": "cnn", "image_shape": list(image_shape), "convs": [list(c) for c in convs],
                    "embedding": embedding, "extra_dim": extra_dim, "mlp_sizes": mlp_sizes,
                    "activation": activation})


# The U-Net decoders' forward passes (conv_transpose2d's `forward`), the faster at the grasp tasks'
# 64 x 64 shapes, alone and in the samplers' batches (benchmarks/results/unet_impls.json): one
# matmul for the 3 x 3 -> 11 x 11 and 29 x 29 -> 63 x 63 layers, XLA's for the 12 x 12 one.
# UNET_LAYER_IMPLS_XLA: XLA's everywhere, the reference the tests hold the chosen ones to.
UNET_LAYER_IMPLS = {"dec0": "matmul", "dec1": "xla", "dec2": "matmul"}
UNET_LAYER_IMPLS_XLA = {"dec0": "xla", "dec1": "xla", "dec2": "xla"}
# The U-Net encoders' weight gradients (conv2d's `weight_grad`; benchmarks/results/weight_grad.json).
UNET_ENCODER_WEIGHT_GRAD = "g_t_patches"


def make_unet(image_shape: tuple[int, int, int] = (64, 64, 1), channels: int = 32, kernel: int = 7,
              stride: int = 2, output_paddings: tuple[int, int, int] = (1, 0, 1),
              head_widths: Sequence[int] = (32, 32), head_out: int = 6,
              layer_impls: dict[str, str] | None = None,
              encoder_weight_grad: str = UNET_ENCODER_WEIGHT_GRAD) -> Network:
    """U-Net affordance predictor (the grasp tasks, paper Sec. VI-B): 3 strided convs, 3 transposed convs with skip
    concatenations, a sigmoid mask, and an MLP head on the bottleneck (e.g. two 3-D finger
    positions). apply(flat, image (H, W, C)) -> (mask (H, W), head (head_out,)). 266,247 params.
    layer_impls: how each decoder runs (UNET_LAYER_IMPLS by default); encoder_weight_grad: how the
    encoders' reverse passes form dw (WEIGHT_GRADS); each choice the same function to round-off."""
    impl = dict(UNET_LAYER_IMPLS if layer_impls is None else layer_impls)
    if set(impl) != set(UNET_LAYER_IMPLS):
        raise ValueError(f"make_unet layer_impls keys {sorted(impl)}: need {sorted(UNET_LAYER_IMPLS)}")
    for layer, forward in impl.items():
        _check_transpose_forward(f"make_unet layer_impls[{layer!r}]", forward)
    if encoder_weight_grad not in WEIGHT_GRADS:
        raise ValueError(f"make_unet encoder_weight_grad={encoder_weight_grad!r}: allowed {WEIGHT_GRADS}")
    enc_dw = encoder_weight_grad
    h, w, c = image_shape
    entries, fan, sizes = [], {}, [(h, w)]
    enc_in = [c, channels, channels]
    for i, cin in enumerate(enc_in):
        entries += [(f"enc{i}/w", (kernel, kernel, cin, channels)), (f"enc{i}/b", (channels,))]
        fan[f"enc{i}/w"] = fan[f"enc{i}/b"] = kernel * kernel * cin
        h, w = _conv_out(h, kernel, stride), _conv_out(w, kernel, stride)
        sizes.append((h, w))
    dec_io = [(channels, channels), (2 * channels, channels), (2 * channels, 1)]
    for i, (cin, cout) in enumerate(dec_io):
        entries += [(f"dec{i}/w", (kernel, kernel, cin, cout)), (f"dec{i}/b", (cout,))]
        fan[f"dec{i}/w"] = fan[f"dec{i}/b"] = kernel * kernel * cin
        h, w = ((h - 1) * stride + kernel + output_paddings[i],) * 2 if h == w else (
            (h - 1) * stride + kernel + output_paddings[i], (w - 1) * stride + kernel + output_paddings[i])
        expect = sizes[2 - i]
        if (h, w) != expect:
            raise ValueError(f"decoder {i} gives {(h, w)}, skip/input has {expect}: check paddings")
    bottleneck = sizes[3][0] * sizes[3][1] * channels
    head_sizes = [bottleneck, *head_widths, head_out]
    dense, dense_fan = _dense_entries("head", head_sizes)
    layout = ParamLayout(tuple(entries + dense))
    fan.update(dense_fan)

    def apply(flat, image):
        p = layout.unflatten(flat)
        e0 = jax.nn.relu(conv2d(image, p["enc0/w"], p["enc0/b"], stride, enc_dw))
        e1 = jax.nn.relu(conv2d(e0, p["enc1/w"], p["enc1/b"], stride, enc_dw))
        e2 = jax.nn.relu(conv2d(e1, p["enc2/w"], p["enc2/b"], stride, enc_dw))
        d0 = jax.nn.relu(conv_transpose2d(e2, p["dec0/w"], p["dec0/b"], stride, output_paddings[0],
                                          impl["dec0"]))
        d1 = jax.nn.relu(conv_transpose2d(jnp.concatenate([d0, e1], -1), p["dec1/w"], p["dec1/b"],
                                          stride, output_paddings[1], impl["dec1"]))
        d2 = conv_transpose2d(jnp.concatenate([d1, e0], -1), p["dec2/w"], p["dec2/b"], stride,
                              output_paddings[2], impl["dec2"])
        mask = jax.nn.sigmoid(d2[..., 0])
        head = _dense_apply(p, "head", len(head_sizes) - 1, e2.reshape(-1), jax.nn.relu)
        return mask, head

    return Network(layout, _init_from(layout, fan), apply,
                   {"kind": "unet", "image_shape": list(image_shape), "channels": channels,
                    "kernel": kernel, "stride": stride, "output_paddings": list(output_paddings),
                    "head_sizes": head_sizes, "layer_impls": impl,
                    "encoder_weight_grad": encoder_weight_grad})
