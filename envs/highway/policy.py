"""Driving policies of the highway tasks: the RGB-D CNN (highway) and the car's SimpleDepthPolicy.

Why: theta is a flat vector in a ParamLayout (envs.policies); `car_policy_action` is a pure
function of (theta, depth, ego state, progress) with simple ops, so an ONNX graph of the real
1/10-scale car's controller can be built from theta and `car_policy_layout()` alone.

highway_car policy (the paper's Sec. VII-A car), units m, rad, s, m/s; all numbers below are exported by
car_policy_layout():
  inputs   depth (12, 16) metres along the camera axis, row 0 = image top (a 16 wide x 12 high
           depth camera, 90 deg horizontal fov); a missing pixel (<= 0, NaN or inf, e.g. no
           return) is replaced by MISSING_DEPTH = 1.0 m before anything else.
           ego_state (4,) = [x, y, yaw, v] in the track frame (x along the track, y lateral,
           lanes at y = +-0.5, yaw 0 = +x, v forward speed); progress_t in [0, 1] = elapsed time
           / HORIZON_S (5.9 s = 59 steps of 0.1 s; clipped to [0, 1]).
  tracking u_lqr = -K (s - ref(t)), ref(t) = [x0 + px(t), y0 + py(t), 0, v0] with (x0, y0, v0) =
           EGO_INIT (-5.5, -0.5, 1.5), p(t) the linear interpolation of the 6-point plan
           (theta[0:12], (6, 2) rows p_0..p_5 at t = 0, 0.2, .., 1, metres relative to (x0, y0);
           p(t) = sum_i p_i max(0, 1 - |5 t - i|), no indexing),
           yaw error wrapped with arctan2(sin, cos); K (2, 4) = dlqr(Q = I, R = I) at v0, dt 0.1.
           Uses all four ego_state entries and t.
  braking  a += 5 clip(sum(w * depth) - 1.0, -2, 0), w = normalised Gaussian over pixels centred
           at the image centre (sigma 3 px across, 1.5 px down).
  residual [a, delta] += 0.1 MLP(depth.reshape(192) row-major), 192 -> 32 -> 32 -> 32 -> 2,
           tanh between layers, linear output, x @ W + b with W (in, out).
  output   accel clipped to [-2, 2] m/s^2, steer to [-0.1, 0.1] rad (the bicycle's bounds).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from envs.policies import Network, ParamLayout, make_cnn_policy, make_mlp
from envs.vehicles import Bicycle, lqr_gain, track_reference

Array = jax.Array

# ---------------------------------------------------------------- highway: the RGB-D CNN
HIGHWAY_CONVS = ((32, 6, 1), (32, 6, 1), (1, 6, 1))
HIGHWAY_WIDTHS = (32, 32)
SPEED_SCALE = 10.0  # the CNN's extra input is v / 10 (m/s)


def make_highway_network(height: int = 32, width: int = 32) -> Network:
    """The reference's actor: convs 4->32->32->1 (kernel 6, stride 1, ReLU), flatten + v/10,
    MLP 32, 32 -> [a, delta]; 53,123 parameters at 32 x 32 (no critic, no log_std)."""
    return make_cnn_policy((height, width, 4), HIGHWAY_CONVS, 1, HIGHWAY_WIDTHS, 2)


def highway_action(net: Network, theta: Array, image: Array, speed: Array) -> Array:
    """image (H, W, 4) = [depth / max_dist, r, g, b], speed m/s -> raw [a, delta] (the bicycle clips)."""
    return net.apply(theta, image, speed / SPEED_SCALE)


# ---------------------------------------------------------------- highway_car: SimpleDepthPolicy
CAR_DEPTH_SHAPE = (12, 16)            # (rows, columns)
CAR_PLAN_POINTS = 6
CAR_BASE_PLAN = ((0.0, 0.0), (2.0, 0.3), (4.0, 0.6), (6.0, 0.6), (8.0, 0.0), (12.0, 0.0))
EGO_INIT = (-5.5, -0.5, 0.0, 1.5)     # x, y, yaw, v of the ego car's start
CAR_AXLE = 0.28
CAR_BICYCLE = Bicycle(axle_length=CAR_AXLE)
HORIZON_S = 5.9                        # progress t = time / 5.9 s (T = 60 steps of 0.1 s)
MISSING_DEPTH = 1.0
BRAKE_GAIN, BRAKE_DEPTH, BRAKE_MIN = 5.0, 1.0, -2.0
BRAKE_SIGMA_PX = (1.5, 3.0)            # (rows, columns)
RESIDUAL_SCALE = 0.1
MLP_WIDTHS = (32, 32, 32)


def car_mlp() -> Network:
    return make_mlp(CAR_DEPTH_SHAPE[0] * CAR_DEPTH_SHAPE[1], MLP_WIDTHS, 2, "tanh")


def car_policy_layout() -> dict:
    """Everything an exporter needs: the ParamLayout of theta (12 plan + 8354 MLP entries), the
    slices, layer shapes / activation, and the constants (gain, start, brake weights)."""
    mlp = car_mlp()
    layout = ParamLayout((("plan", (CAR_PLAN_POINTS, 2)),)).concat(mlp.layout, prefix="mlp/")
    n_plan = CAR_PLAN_POINTS * 2
    layers = [{"weight": f"mlp/dense{i}/w", "bias": f"mlp/dense{i}/b",
               "shape": [a, b], "activation": "tanh" if i < len(MLP_WIDTHS) else "linear"}
              for i, (a, b) in enumerate(zip(mlp.info["sizes"][:-1], mlp.info["sizes"][1:]))]
    return {
        "layout": layout, "size": layout.size, "entries": layout.describe(),
        "plan_slice": (0, n_plan), "mlp_slice": (n_plan, layout.size),
        "plan_shape": [CAR_PLAN_POINTS, 2], "mlp_layers": layers, "mlp_params": mlp.size,
        "gain": np.asarray(car_gain()).tolist(), "ego_init": list(EGO_INIT),
        "brake_weights": np.asarray(brake_weights()).tolist(),
        "missing_depth_m": MISSING_DEPTH, "horizon_s": HORIZON_S, "residual_scale": RESIDUAL_SCALE,
        "brake": {"gain": BRAKE_GAIN, "depth_m": BRAKE_DEPTH, "min": BRAKE_MIN},
        "action_bounds": {"accel_mps2": CAR_BICYCLE.max_accel, "steer_rad": CAR_BICYCLE.max_steer},
    }


@functools.lru_cache(maxsize=None)
def car_gain() -> np.ndarray:
    """(2, 4) LQR gain of the ego tracker: dlqr(Q = I, R = I) linearised at v0 = 1.5 m/s."""
    return lqr_gain(CAR_BICYCLE, 0.0, EGO_INIT[3]).astype(np.float32)


@functools.lru_cache(maxsize=None)
def brake_weights() -> np.ndarray:
    """(12, 16) normalised Gaussian pixel weights centred on the image centre."""
    rows, cols = CAR_DEPTH_SHAPE
    r = np.arange(rows) + 0.5 - rows / 2
    c = np.arange(cols) + 0.5 - cols / 2
    w = np.exp(-0.5 * ((r[:, None] / BRAKE_SIGMA_PX[0]) ** 2 + (c[None, :] / BRAKE_SIGMA_PX[1]) ** 2))
    return (w / w.sum()).astype(np.float32)


def car_base_theta(key) -> Array:
    """The base plan with a freshly initialised MLP (the start of gradient training)."""
    mlp = car_mlp()
    return jnp.concatenate([jnp.asarray(CAR_BASE_PLAN, jnp.float32).reshape(-1), mlp.init(key)])


def fill_depth(depth: Array) -> Array:
    """Missing pixels (<= 0 or not finite) -> MISSING_DEPTH metres."""
    ok = jnp.isfinite(depth) & (depth > 0.0)
    return jnp.where(ok, depth, MISSING_DEPTH)


def hat_interpolate(points: Array, t: Array) -> Array:
    """Linear interpolation of points (n, 2) at t in [0, 1] (clipped) written without indexing:
    sum_i p_i max(0, 1 - |t (n - 1) - i|) (equals envs.vehicles.linear_interpolate; ONNX-friendly)."""
    n = points.shape[0]
    u = jnp.clip(t, 0.0, 1.0) * (n - 1)
    w = jnp.maximum(0.0, 1.0 - jnp.abs(u - jnp.arange(n, dtype=points.dtype)))
    return w @ points


def car_policy_action(theta: Array, depth: Array, ego_state: Array, progress_t: Array) -> Array:
    """(accel m/s^2, steer rad) of the car policy, clipped to the bicycle bounds (module doc)."""
    n_plan = CAR_PLAN_POINTS * 2
    plan = theta[:n_plan].reshape(CAR_PLAN_POINTS, 2)
    d = fill_depth(depth)
    init = jnp.asarray(EGO_INIT, theta.dtype)
    offset = hat_interpolate(plan, progress_t)
    ref = init.at[:2].add(offset)
    u = track_reference(jnp.asarray(car_gain(), theta.dtype), ego_state, ref)
    mean_depth = jnp.sum(jnp.asarray(brake_weights(), theta.dtype) * d)
    brake = BRAKE_GAIN * jnp.clip(mean_depth - BRAKE_DEPTH, BRAKE_MIN, 0.0)
    u = u + jnp.stack([brake, jnp.zeros_like(brake)])
    u = u + RESIDUAL_SCALE * car_mlp().apply(theta[n_plan:], d.reshape(-1))
    lim = jnp.asarray([CAR_BICYCLE.max_accel, CAR_BICYCLE.max_steer], theta.dtype)
    return jnp.clip(u, -lim, lim)
