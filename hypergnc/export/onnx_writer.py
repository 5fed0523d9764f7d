"""Write the bundle's ONNX graphs from NumPy weights with ``onnx.helper`` (opset 18, one file, no external data).

- ``modulate.onnx``: ``embedding`` (1, 5) → ``W{i}`` (out, in), ``b{i}`` (out,) for every layer.
- ``policy.onnx``: ``obs`` (batch, obs_dim) and the dynamic weights → ``actions`` (batch, num_thrusters), the
  thruster command per the spec (Beta mean, or Gaussian mean clipped to [0, 1]; binary thrusters thresholded), and
  ``raw`` (the command before thresholding).
- ``policy_fixed.onnx``: ``obs`` → ``actions``, ``raw`` with one embedding's weights baked in as constants.
"""

from __future__ import annotations

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

from hypergnc.runtime.network import Network

OPSET = 18
ACT_OPS = {"tanh": "Tanh", "elu": "Elu", "relu": "Relu"}


class _Graph:
    def __init__(self) -> None:
        self.nodes: list = []
        self.inits: list = []
        self.count = 0

    def const(self, name: str, value) -> str:
        self.inits.append(numpy_helper.from_array(np.asarray(value, dtype=np.float32), name))
        return name

    def const_i64(self, name: str, value) -> str:
        self.inits.append(numpy_helper.from_array(np.asarray(value, dtype=np.int64), name))
        return name

    def op(self, op_type: str, inputs: list[str], n_out: int = 1, **attrs) -> str | list[str]:
        self.count += 1
        outs = [f"{op_type.lower()}_{self.count}_{k}" for k in range(n_out)]
        self.nodes.append(helper.make_node(op_type, inputs, outs, **attrs))
        return outs[0] if n_out == 1 else outs

    def act(self, name: str, x: str) -> str:
        if name == "identity":
            return x
        return self.op(ACT_OPS[name], [x])


def _model(g: _Graph, inputs, outputs, name: str, metadata: dict[str, str]) -> onnx.ModelProto:
    graph = helper.make_graph(g.nodes, name, inputs, outputs, initializer=g.inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)], producer_name="hypergnc")
    model.ir_version = 9
    helper.set_model_props(model, metadata)
    onnx.checker.check_model(model, full_check=True)
    return model


def modulate_model(net: Network, metadata: dict[str, str]) -> onnx.ModelProto:
    if net.kind != "hyper":
        raise ValueError("modulate.onnx is for hypernet policies")
    g = _Graph()
    outputs = []
    s = net.scale
    for i, layer in enumerate(net.layers):
        h = "embedding"
        for j, (w, b) in enumerate(layer.gen):
            h = g.op("Gemm", [h, g.const(f"l{i}_gen{j}_w", w), g.const(f"l{i}_gen{j}_b", b)], transB=1)
            h = g.act(net.generator_activation, h)
        heads = g.op("Gemm", [h, g.const(f"l{i}_heads_w", layer.heads_weight),
                              g.const(f"l{i}_heads_b", layer.heads_bias)], transB=1)
        o, n_in = layer.shape
        split = g.const_i64(f"l{i}_split", [o, n_in, o, n_in, o, 1, o, 1])
        q_ws, k_ws, q_wa, k_wa, q_bs, k_bs, q_ba, k_ba = g.op("Split", [heads, split], n_out=8, axis=1)
        outer_s = g.op("MatMul", [g.op("Transpose", [q_ws], perm=[1, 0]), k_ws])
        outer_a = g.op("MatMul", [g.op("Transpose", [q_wa], perm=[1, 0]), k_wa])
        one = g.const(f"l{i}_one", 1.0)
        scale = g.const(f"l{i}_scale", s)
        w_scale = g.op("Add", [one, g.op("Mul", [scale, outer_s])])
        w_dyn = g.op("Add", [g.op("Mul", [g.const(f"l{i}_w", layer.weight), w_scale]),
                             g.op("Mul", [scale, outer_a])])
        b_scale = g.op("Add", [one, g.op("Mul", [scale, g.op("Mul", [q_bs, k_bs])])])
        b_add = g.op("Mul", [scale, g.op("Mul", [q_ba, k_ba])])
        b_dyn = g.op("Add", [g.op("Mul", [g.const(f"l{i}_b", layer.bias), b_scale]), b_add])
        shape = g.const_i64(f"l{i}_bshape", [o])
        g.nodes.append(helper.make_node("Identity", [w_dyn], [f"W{i}"]))
        g.nodes.append(helper.make_node("Reshape", [b_dyn, shape], [f"b{i}"]))
        outputs += [helper.make_tensor_value_info(f"W{i}", TensorProto.FLOAT, [o, n_in]),
                    helper.make_tensor_value_info(f"b{i}", TensorProto.FLOAT, [o])]
    inputs = [helper.make_tensor_value_info("embedding", TensorProto.FLOAT, [1, net.layers[0].gen[0][0].shape[1]])]
    return _model(g, inputs, outputs, "hypergnc_modulate", metadata)


def policy_model(net: Network, kind: str, threshold: float, metadata: dict[str, str],
                 fixed: list[tuple[np.ndarray, np.ndarray]] | None = None) -> onnx.ModelProto:
    g = _Graph()
    inputs = [helper.make_tensor_value_info("obs", TensorProto.FLOAT, ["batch", net.obs_dim])]
    x = g.op("Div", [g.op("Sub", ["obs", g.const("norm_mean", net.norm_mean)]),
                     g.const("norm_std_eps", net.norm_std + net.norm_eps)])
    for i, layer in enumerate(net.layers):
        o, n_in = layer.shape
        if fixed is None:
            w, b = f"W{i}", f"b{i}"
            inputs += [helper.make_tensor_value_info(w, TensorProto.FLOAT, [o, n_in]),
                       helper.make_tensor_value_info(b, TensorProto.FLOAT, [o])]
        else:
            w, b = g.const(f"W{i}", fixed[i][0]), g.const(f"b{i}", fixed[i][1])
        x = g.op("Gemm", [x, w, b], transB=1)
        if i < len(net.layers) - 1:
            x = g.act(net.activation, x)
    if net.output == "beta":
        n = net.out_dim // 2
        a, b = g.op("Split", [x, g.const_i64("beta_split", [n, n])], n_out=2, axis=1)
        one = g.const("one", 1.0)
        alpha = g.op("Add", [g.op("Softplus", [a]), one])
        beta = g.op("Add", [g.op("Softplus", [b]), one])
        cmd = g.op("Div", [alpha, g.op("Add", [alpha, beta])])
        num = n
    else:
        cmd = g.op("Clip", [x, g.const("zero_c", 0.0), g.const("one_c", 1.0)])
        num = net.out_dim
    g.nodes.append(helper.make_node("Identity", [cmd], ["raw"]))
    if kind == "binary":
        on = g.op("Greater", ["raw", g.const("threshold", threshold)])
        g.nodes.append(helper.make_node("Cast", [on], ["actions"], to=TensorProto.FLOAT))
    else:
        g.nodes.append(helper.make_node("Identity", ["raw"], ["actions"]))
    outputs = [helper.make_tensor_value_info("actions", TensorProto.FLOAT, ["batch", num]),
               helper.make_tensor_value_info("raw", TensorProto.FLOAT, ["batch", num])]
    return _model(g, inputs, outputs, "hypergnc_policy_fixed" if fixed else "hypergnc_policy", metadata)
