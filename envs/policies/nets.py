"""CNN driving / drone policies, MLPs and a U-Net affordance predictor over flat parameters.

Why: the vision tasks' policies (the paper's Sec. VI-B) in one place. A `Network` is a static layout plus
pure `init(key) -> flat` and `apply(flat, *inputs)` for ONE example (images HWC); vmap to batch.
Sizes reproduce the reference's: driving actor 53,123, drone 83,619, affordance U-Net 266,247.
Their convolutions and the convolutions' reverse passes are envs.policies.conv_passes'.
"""

from __future__ import annotations

import dataclasses
from typing import Callable, Sequence

import jax
import jax.numpy as jnp

from envs.policies.conv_passes import conv2d, conv_transpose2d
from envs.policies.layout import ParamLayout

Array = jax.Array
ACTIVATIONS: dict[str, Callable] = {"relu": jax.nn.relu, "tanh": jnp.tanh, "elu": jax.nn.elu}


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


def make_unet(image_shape: tuple[int, int, int] = (64, 64, 1), channels: int = 32, kernel: int = 7,
              stride: int = 2, output_paddings: tuple[int, int, int] = (1, 0, 1),
              head_widths: Sequence[int] = (32, 32), head_out: int = 6) -> Network:
    """U-Net affordance predictor (the grasp tasks, paper Sec. VI-B): 3 strided convs, 3 transposed convs with skip
    concatenations, a sigmoid mask, and an MLP head on the bottleneck (e.g. two 3-D finger
    positions). apply(flat, image (H, W, C)) -> (mask (H, W), head (head_out,)). 266,247 params."""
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
        e0 = jax.nn.relu(conv2d(image, p["enc0/w"], p["enc0/b"], stride))
        e1 = jax.nn.relu(conv2d(e0, p["enc1/w"], p["enc1/b"], stride))
        e2 = jax.nn.relu(conv2d(e1, p["enc2/w"], p["enc2/b"], stride))
        d0 = jax.nn.relu(conv_transpose2d(e2, p["dec0/w"], p["dec0/b"], stride, output_paddings[0]))
        d1 = jax.nn.relu(conv_transpose2d(jnp.concatenate([d0, e1], -1), p["dec1/w"], p["dec1/b"],
                                          stride, output_paddings[1]))
        d2 = conv_transpose2d(jnp.concatenate([d1, e0], -1), p["dec2/w"], p["dec2/b"], stride,
                              output_paddings[2])
        mask = jax.nn.sigmoid(d2[..., 0])
        head = _dense_apply(p, "head", len(head_sizes) - 1, e2.reshape(-1), jax.nn.relu)
        return mask, head

    return Network(layout, _init_from(layout, fan), apply,
                   {"kind": "unet", "image_shape": list(image_shape), "channels": channels,
                    "kernel": kernel, "stride": stride, "output_paddings": list(output_paddings),
                    "head_sizes": head_sizes})
