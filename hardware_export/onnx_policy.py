"""The highway_car policy as an ONNX graph built node by node with onnx.helper, from theta alone.

Why: the car runs ONNX Runtime, not JAX. The graph is the whole closed-loop policy of
envs.highway.policy.car_policy_action (missing-depth fill, LQR tracking of the waypoint plan at
progress t, vision braking, tanh MLP residual, action clip), batched over a leading axis N.
Inputs depth (N, 12, 16) m, ego_state (N, 4) [x, y, yaw, v], progress (N, 1); output action (N, 2).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

OPSET = 17            # read by ONNX Runtime >= 1.14 (2023); pinned, not the converter's default
INPUTS = ("depth", "ego_state", "progress")
OUTPUT = "action"


def _const(name: str, value) -> Any:
    from onnx import numpy_helper

    return numpy_helper.from_array(np.asarray(value, np.float32), name=name)


def build_car_policy_model(theta: np.ndarray, spec: dict) -> Any:
    """onnx.ModelProto of the car policy for flat `theta` and `spec` = car_policy_layout()."""
    import onnx
    from onnx import TensorProto, helper

    theta = np.asarray(theta, np.float32)
    if theta.shape != (spec["size"],):
        raise ValueError(f"theta has shape {theta.shape}; the car policy needs ({spec['size']},)")
    rows, cols = spec["depth_shape"]
    p0, p1 = spec["plan_slice"]
    plan = theta[p0:p1].reshape(spec["plan_shape"])                     # (P, 2)
    n_points = plan.shape[0]
    params = spec["layout"].unflatten(theta)
    nodes, inits = [], []

    def const(name, value):
        inits.append(_const(name, value))
        return name

    def node(op, inputs, output, **attrs):
        nodes.append(helper.make_node(op, list(inputs), [output], name=output, **attrs))
        return output

    # missing depth (<= 0, NaN, inf) -> missing_depth_m
    d = "depth"
    bad = node("Or", [node("IsNaN", [d], "d_nan"), node("IsInf", [d], "d_inf")], "d_bad0")
    bad = node("Or", [bad, node("LessOrEqual", [d, const("zero", 0.0)], "d_nonpos")], "d_bad")
    d = node("Where", [bad, const("missing_depth", spec["missing_depth_m"]), d], "depth_filled")
    flat = node("Reshape", [d, const_i64(inits, "flat_shape", [-1, rows * cols])], "depth_flat")

    # reference: hat-function weights of the linear interpolation at u = t (P - 1)
    t = node("Clip", ["progress", const("t_lo", 0.0), const("t_hi", 1.0)], "t_clipped")
    u = node("Mul", [t, const("t_scale", float(n_points - 1))], "u")
    dist = node("Abs", [node("Sub", [u, const("knots", np.arange(n_points)[None, :])], "u_minus_j")], "u_dist")
    hat = node("Relu", [node("Sub", [const("one", 1.0), dist], "one_minus_dist")], "hat")  # (N, P)
    offset = node("MatMul", [hat, const("plan", plan)], "plan_offset")                     # (N, 2)
    ref = node("Add", [const("ego_init", spec["ego_init"]),
                       node("MatMul", [offset, const("xy_to_state", np.eye(2, 4))], "offset4")], "ref")
    err = node("Sub", ["ego_state", ref], "err")
    # yaw error wrapped to [-pi, pi): e - 2 pi floor((e + pi) / 2 pi)
    yaw = node("MatMul", [err, const("pick_yaw", np.eye(4)[:, 2:3])], "yaw_err")           # (N, 1)
    turns = node("Floor", [node("Div", [node("Add", [yaw, const("pi", np.pi)], "yaw_pi"),
                                        const("two_pi", 2 * np.pi)], "yaw_turns_f")], "yaw_turns")
    fix = node("Mul", [turns, const("minus_two_pi", -2 * np.pi)], "yaw_fix")
    fix = node("MatMul", [fix, const("yaw_row", np.eye(4)[2:3])], "yaw_fix4")
    err = node("Add", [err, fix], "err_wrapped")
    u_lqr = node("MatMul", [err, const("minus_gain_t", -np.asarray(spec["gain"]).T)], "u_lqr")

    # vision braking on the Gaussian-weighted mean depth
    mean_d = node("MatMul", [flat, const("brake_w", np.asarray(spec["brake_weights"]).reshape(-1, 1))], "mean_depth")
    brake = spec["brake"]
    b = node("Clip", [node("Sub", [mean_d, const("brake_depth", brake["depth_m"])], "brake_x"),
                      const("brake_min", brake["min"]), const("brake_max", 0.0)], "brake_clip")
    b = node("Mul", [b, const("brake_gain", brake["gain"])], "brake_a")
    b = node("MatMul", [b, const("accel_row", [[1.0, 0.0]])], "brake_u")

    # residual MLP on the flattened depth
    x = flat
    for i, layer in enumerate(spec["mlp_layers"]):
        x = node("Add", [node("MatMul", [x, const(f"w{i}", params[layer["weight"]])], f"mlp{i}_mm"),
                         const(f"b{i}", params[layer["bias"]])], f"mlp{i}")
        if layer["activation"] == "tanh":
            x = node("Tanh", [x], f"mlp{i}_tanh")
    res = node("Mul", [x, const("residual_scale", spec["residual_scale"])], "residual")

    total = node("Add", [node("Add", [u_lqr, b], "u_track_brake"), res], "u_raw")
    bounds = spec["action_bounds"]
    lim = np.asarray([bounds["accel_mps2"], bounds["steer_rad"]])
    node("Max", [node("Min", [total, const("u_max", lim)], "u_upper"), const("u_min", -lim)], OUTPUT)

    graph = helper.make_graph(
        nodes, "radium_highway_car_policy",
        [helper.make_tensor_value_info("depth", TensorProto.FLOAT, ["N", rows, cols]),
         helper.make_tensor_value_info("ego_state", TensorProto.FLOAT, ["N", 4]),
         helper.make_tensor_value_info("progress", TensorProto.FLOAT, ["N", 1])],
        [helper.make_tensor_value_info(OUTPUT, TensorProto.FLOAT, ["N", 2])],
        initializer=inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)],
                              producer_name="radium-pipeline")
    model.ir_version = 8  # the IR of opset 17: older runtimes refuse newer IR versions
    onnx.checker.check_model(model, full_check=True)
    return model


def const_i64(inits: list, name: str, value) -> str:
    from onnx import numpy_helper

    inits.append(numpy_helper.from_array(np.asarray(value, np.int64), name=name))
    return name


def save_model(model, path: Path) -> Path:
    """Serialise atomically (temporary file, then rename)."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(model.SerializeToString())
    tmp.replace(path)
    return path


def run_onnx(path_or_bytes, depth: np.ndarray, ego_state: np.ndarray, progress: np.ndarray) -> np.ndarray:
    """ONNX Runtime (CPU) on a batch: depth (N, 12, 16), ego_state (N, 4), progress (N,) -> (N, 2)."""
    import onnxruntime as ort

    src = str(path_or_bytes) if isinstance(path_or_bytes, Path) else path_or_bytes
    session = ort.InferenceSession(src, providers=["CPUExecutionProvider"])
    feeds = {"depth": np.asarray(depth, np.float32), "ego_state": np.asarray(ego_state, np.float32),
             "progress": np.asarray(progress, np.float32).reshape(-1, 1)}
    return session.run([OUTPUT], feeds)[0]
