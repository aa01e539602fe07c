"""The policies' convolutions, differentiated by hand-written patch products or, with $RADIUM_CONV_PASSES=xla, by JAX.
Why: XLA:CPU runs a convolution's gradients (dilated / transposed convolutions) slowly; other backends (GPU) may not need this.
"""

from __future__ import annotations

import functools
import os

import jax
import jax.numpy as jnp
import numpy as np

Array = jax.Array
PASSES_ENV = "RADIUM_CONV_PASSES"
PASSES = ("xla_cpu", "xla")  # the first is the default
_DIMS = ("NHWC", "HWIO", "NHWC")
# A transposed conv runs forward as one matmul while its tap blocks (H W k k Cout floats) are at most
# this many, else as XLA's: so the U-Net's dec0 (14,112) and dec2 (41,209) by matmul, dec1 (225,792)
# by XLA's, the mix that ran the grasp tasks' U-Net 0.89-0.94x forward and 0.94-0.97x with its
# gradient of XLA's everywhere (benchmarks/results/unet_impls.json); no other shape was measured.
_MATMUL_TAP_FLOATS = 1 << 16


def conv_passes() -> str:
    """$RADIUM_CONV_PASSES, read when a network is traced: "xla_cpu" (default) or "xla"."""
    value = os.environ.get(PASSES_ENV) or PASSES[0]
    if value not in PASSES:
        raise ValueError(f"${PASSES_ENV}={value!r}: allowed {', '.join(PASSES)} (default {PASSES[0]})")
    return value


def conv2d(x: Array, w: Array, b: Array, stride: int = 1) -> Array:
    """x: (H, W, Cin), w: (k, k, Cin, Cout), b: (Cout,) -> VALID convolution (H', W', Cout)."""
    if conv_passes() == "xla":
        return _conv_by_xla(x, w, stride) + b
    return _conv_valid(x, w, stride) + b


def conv_transpose2d(x: Array, w: Array, b: Array, stride: int, output_padding: int = 0) -> Array:
    """x: (H, W, Cin), w: (k, k, Cin, Cout) -> ((H-1) s + k + p, ..., Cout), PyTorch's size rule
    (the `output_padding` rows and columns at the far edge get the bias only, as in PyTorch)."""
    if conv_passes() == "xla":
        y = _conv_transpose_by_xla(x, w, stride)
    else:
        y = _conv_transpose_valid(x, w, stride)
    if output_padding:
        y = jnp.pad(y, ((0, output_padding), (0, output_padding), (0, 0)))
    return y + b


def _conv_by_xla(x: Array, w: Array, stride: int) -> Array:
    return jax.lax.conv_general_dilated(x[None], w, (stride, stride), "VALID",
                                        dimension_numbers=_DIMS)[0]


def _conv_transpose_by_xla(x: Array, w: Array, stride: int) -> Array:
    return jax.lax.conv_transpose(x[None], w, (stride, stride), "VALID", dimension_numbers=_DIMS)[0]


def _patches(x: Array, k: int, stride: int, ho: int, wo: int) -> Array:
    """x: (H, W, C) -> (ho, wo, k*k*C) patches as one gather, patch index (di * k + dj) * C + c
    (HWIO's), so that the conv is patches @ w.reshape(k*k*Cin, Cout).

    Why one gather: XLA:CPU runs the k*k strided slices as k*k copies; the gather gave the same
    floats, the U-Net's value_and_grad 0.92-0.96x (benchmarks/results/patches.json)."""
    h, wd, c = x.shape
    rows = np.arange(ho)[:, None, None, None] * stride + np.arange(k)[None, None, :, None]
    cols = np.arange(wo)[None, :, None, None] * stride + np.arange(k)[None, None, None, :]
    pixel = jnp.asarray((rows * wd + cols).reshape(ho, wo, k * k), jnp.int32)
    return x.reshape(h * wd, c)[pixel].reshape(ho, wo, k * k * c)


@functools.partial(jax.custom_vjp, nondiff_argnums=(2,))
def _conv_valid(x: Array, w: Array, stride: int) -> Array:
    """XLA's convolution forward; its reverse pass through the patch matrix product instead.

    Why: XLA:CPU's transposed convolutions (the gradients of a conv) are slow inside a scan, as
    the closed loops run the policies; the patch products give the same gradients to round-off."""
    return _conv_by_xla(x, w, stride)


def _conv_valid_fwd(x, w, stride):
    return _conv_by_xla(x, w, stride), (x, w)


def _conv_valid_bwd(stride, residuals, cotangent):
    """dx: the patch cotangents g @ w^T added into place phase by phase; dw from the gathered
    patches (n, k*k*Cin) and the cotangent g (n, Cout), in one of two forms (the same sum):

    stride 1 (the CNN policies): patches^T @ g, which XLA:CPU runs as one dot over both arrays'
    first axis. Strided (the U-Net's encoders): (g^T @ patches)^T, kept as written by an
    optimization barrier (XLA would fold the transpose back into the first form), which ran the
    U-Net's value_and_grad 0.93-0.98x of the first (benchmarks/results/weight_grad.json, which
    measured only those strided encoders)."""
    x, w = residuals
    k, cin, cout = w.shape[0], w.shape[2], w.shape[3]
    ho, wo = cotangent.shape[0], cotangent.shape[1]
    g = cotangent.reshape(ho * wo, cout)
    dx = _patch_cotangents_to_image(g @ w.reshape(k * k * cin, cout).T, x.shape, k, stride, ho, wo)
    cols = _patches(x, k, stride, ho, wo)
    if stride > 1:
        dw = jax.lax.optimization_barrier(g.T @ cols.reshape(ho * wo, -1)).T.reshape(w.shape)
    else:
        dw = jax.vjp(lambda b: cols @ b.reshape(k * k * cin, -1), w)[1](cotangent)[0]
    return dx, dw


_conv_valid.defvjp(_conv_valid_fwd, _conv_valid_bwd)


def _patch_cotangents_to_image(patch_ct: Array, x_shape: tuple, k: int, stride: int, ho: int,
                               wo: int) -> Array:
    """patch_ct: (ho wo, k k C), the cotangent of the patch matrix -> its image's (H, W, C).

    Why: JAX's own transpose of the k*k patch slices pads each to the full image and adds them
    up; added into place one output phase at a time (1/stride^2 of the pixels each), the floats
    are the same, summed in the same order (the last tap first, as reverse mode adds them), with
    fewer copies."""
    h, wd, c = x_shape
    placed = _place_taps(patch_ct.reshape(ho, wo, k, k, c), stride, last_tap_first=True)
    return jnp.pad(placed, ((0, h - placed.shape[0]), (0, wd - placed.shape[1]), (0, 0)))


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


def _conv_transpose_by_matmul(x: Array, w: Array, stride: int) -> Array:
    """The same transposed convolution as one (H W, Cin) @ (Cin, k k Cout) product, whose k*k tap
    blocks are then added into place one output phase at a time: out[s a + r] = sum_q Y[a - q, s q + r].

    Why: XLA:CPU runs a transposed convolution over the stride-dilated input, mostly on zeros."""
    k, cin, cout = w.shape[0], w.shape[2], w.shape[3]
    h, wd = x.shape[0], x.shape[1]
    taps = jnp.transpose(w[::-1, ::-1], (2, 0, 1, 3)).reshape(cin, k * k * cout)  # y[s i + d] += x[i] w[k-1-d]
    return _place_taps((x.reshape(h * wd, cin) @ taps).reshape(h, wd, k, k, cout), stride)


def _transpose_forward(x: Array, w: Array, stride: int) -> Array:
    """The transposed conv's forward: one matmul for small tap blocks, else XLA's (_MATMUL_TAP_FLOATS)."""
    taps = x.shape[0] * x.shape[1] * w.shape[0] * w.shape[1] * w.shape[3]
    if taps <= _MATMUL_TAP_FLOATS:
        return _conv_transpose_by_matmul(x, w, stride)
    return _conv_transpose_by_xla(x, w, stride)


@functools.partial(jax.custom_vjp, nondiff_argnums=(2,))
def _conv_transpose_valid(x: Array, w: Array, stride: int) -> Array:
    """A transposed convolution forward (_transpose_forward); its reverse pass by hand (a conv and a matmul).

    Why: XLA:CPU differentiates a transposed convolution through slow dilated convolutions; a
    convolution and a matmul do the same reverse pass without the stride's zeros."""
    return _transpose_forward(x, w, stride)


def _conv_transpose_valid_fwd(x, w, stride):
    return _transpose_forward(x, w, stride), (x, w)


def _conv_transpose_valid_bwd(stride, residuals, cotangent):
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
