"""Write the bundle's ONNX graphs from NumPy weights with ``onnx.helper`` (opset 18, one file, no external data).

- ``modulate.onnx``: ``embedding`` (1, 5) → ``W{i}`` (out, in), ``b{i}`` (out,) for every layer.
- ``policy.onnx``: ``obs`` (batch, obs_dim) and the dynamic weights → ``actions`` (batch, num_thrusters), the
  thruster command per the spec (Beta mean, or Gaussian mean clipped to [0, 1]; binary thrusters thresholded), and
  ``raw`` (the command before thresholding).
- ``policy_fixed.onnx``: ``obs`` → ``actions``, ``raw`` with one embedding's weights baked in as constants.

Every node and tensor is named by its place (``layer0/gen1/gemm``, ``head/beta/alpha``), the inputs and outputs carry
doc strings (the observation's slot layout, the thrusters), and the metadata holds the bundle's ``spec.json``, so
Netron shows what each number means.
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
        self.scope = ""
        self.used: dict[str, int] = {}

    def const(self, name: str, value) -> str:
        self.inits.append(numpy_helper.from_array(np.asarray(value, dtype=np.float32), name))
        return name

    def name_init(self, tensor) -> str:
        self.inits.append(tensor)
        return tensor.name

    def const_i64(self, name: str, value) -> str:
        self.inits.append(numpy_helper.from_array(np.asarray(value, dtype=np.int64), name))
        return name

    def _name(self, what: str) -> str:
        base = f"{self.scope}/{what}" if self.scope else what
        k = self.used.get(base, 0)
        self.used[base] = k + 1
        return base if k == 0 else f"{base}_{k}"

    def op(self, op_type: str, inputs: list[str], n_out: int = 1, name: str | None = None,
           outputs: list[str] | None = None, **attrs) -> str | list[str]:
        """A node named ``scope/name`` (default: the op type); its outputs are named after it (or ``outputs``)."""
        node = self._name(name or op_type.lower())
        outs = outputs or ([node] if n_out == 1 else [f"{node}:{k}" for k in range(n_out)])
        self.nodes.append(helper.make_node(op_type, inputs, outs, name=node, **attrs))
        return outs[0] if n_out == 1 else outs

    def act(self, name: str, x: str) -> str:
        if name == "identity":
            return x
        return self.op(ACT_OPS[name], [x], name=name)


def _model(g: _Graph, inputs, outputs, name: str, metadata: dict[str, str], doc: str = "") -> onnx.ModelProto:
    graph = helper.make_graph(g.nodes, name, inputs, outputs, initializer=g.inits, doc_string=doc)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)], producer_name="hypergnc")
    model.ir_version = 9
    helper.set_model_props(model, metadata)
    onnx.checker.check_model(model, full_check=True)
    return model


def modulate_model(net: Network, metadata: dict[str, str], docs: dict[str, str] | None = None) -> onnx.ModelProto:
    docs = docs or {}
    if net.kind != "hyper":
        raise ValueError("modulate.onnx is for hypernet policies")
    g = _Graph()
    outputs = []
    s = net.scale
    for i, layer in enumerate(net.layers):
        h = "embedding"
        for j, (w, b) in enumerate(layer.gen):
            g.scope = f"layer{i}/gen{j}"
            h = g.op("Gemm", [h, g.const(f"l{i}_gen{j}_w", w), g.const(f"l{i}_gen{j}_b", b)], transB=1)
            h = g.act(net.generator_activation, h)
        g.scope = f"layer{i}/modulation"
        heads = g.op("Gemm", [h, g.const(f"l{i}_heads_w", layer.heads_weight),
                              g.const(f"l{i}_heads_b", layer.heads_bias)], transB=1, name="heads")
        o, n_in = layer.shape
        split = g.const_i64(f"l{i}_split", [o, n_in, o, n_in, o, 1, o, 1])
        q_ws, k_ws, q_wa, k_wa, q_bs, k_bs, q_ba, k_ba = g.op(
            "Split", [heads, split], n_out=8, axis=1, name="qk",
            outputs=[g._name(n) for n in ("q_w_scale", "k_w_scale", "q_w_add", "k_w_add", "q_b_scale", "k_b_scale",
                                          "q_b_add", "k_b_add")])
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
        g.op("Identity", [w_dyn], name="W", outputs=[f"W{i}"])
        g.op("Reshape", [b_dyn, shape], name="b", outputs=[f"b{i}"])
        outputs += [helper.make_tensor_value_info(f"W{i}", TensorProto.FLOAT, [o, n_in],
                                                  doc_string=f"layer {i} dynamic weights W_dyn (out {o}, in {n_in})"),
                    helper.make_tensor_value_info(f"b{i}", TensorProto.FLOAT, [o],
                                                  doc_string=f"layer {i} dynamic bias b_dyn ({o})")]
    g.scope = ""
    inputs = [helper.make_tensor_value_info("embedding", TensorProto.FLOAT, [1, net.layers[0].gen[0][0].shape[1]],
                                            doc_string=docs.get("embedding", ""))]
    return _model(g, inputs, outputs, "hypergnc_modulate", metadata,
                  "mission embedding -> every layer's dynamic weights (recompute only when the embedding changes)")


def _head_and_command(g: _Graph, x: str, output: str, out_dim: int, kind: str, threshold: float,
                      docs: dict[str, str]) -> list:
    """The output head (Beta mean or clipped Gaussian mean) and the command outputs (``raw``, ``actions``: the
    valves thresholded for a binary robot) of a policy graph whose last layer gave ``x``; the graph's outputs."""
    g.scope = f"head/{output}"
    if output == "beta":
        n = out_dim // 2
        a, b = g.op("Split", [x, g.const_i64("beta_split", [n, n])], n_out=2, axis=1, name="split",
                    outputs=[g._name("alpha_logit"), g._name("beta_logit")])
        one = g.const("one", 1.0)
        alpha = g.op("Add", [g.op("Softplus", [a]), one], name="alpha")
        beta = g.op("Add", [g.op("Softplus", [b]), one], name="beta")
        cmd = g.op("Div", [alpha, g.op("Add", [alpha, beta], name="alpha_plus_beta")], name="mean")
        num = n
    else:
        cmd = g.op("Clip", [x, g.const("zero_c", 0.0), g.const("one_c", 1.0)], name="mean_clipped")
        num = out_dim
    g.scope = "command"
    g.op("Identity", [cmd], name="raw", outputs=["raw"])
    if kind == "binary":
        on = g.op("Greater", ["raw", g.const("threshold", threshold)], name="valve_open")
        g.op("Cast", [on], to=TensorProto.FLOAT, name="actions", outputs=["actions"])
    else:
        g.op("Identity", ["raw"], name="actions", outputs=["actions"])
    return [helper.make_tensor_value_info("actions", TensorProto.FLOAT, ["batch", num],
                                          doc_string=docs.get("actions", "")),
            helper.make_tensor_value_info("raw", TensorProto.FLOAT, ["batch", num],
                                          doc_string="the command before binary thresholding")]


def policy_model(net: Network, kind: str, threshold: float, metadata: dict[str, str],
                 fixed: list[tuple[np.ndarray, np.ndarray]] | None = None,
                 docs: dict[str, str] | None = None) -> onnx.ModelProto:
    docs = docs or {}
    g = _Graph()
    inputs = [helper.make_tensor_value_info("obs", TensorProto.FLOAT, ["batch", net.obs_dim],
                                            doc_string=docs.get("obs", ""))]
    g.scope = "normalize"
    x = g.op("Div", [g.op("Sub", ["obs", g.const("norm_mean", net.norm_mean)], name="centre"),
                     g.const("norm_std_eps", net.norm_std + net.norm_eps)], name="scale")
    for i, layer in enumerate(net.layers):
        o, n_in = layer.shape
        g.scope = f"layer{i}"
        if fixed is None:
            w, b = f"W{i}", f"b{i}"
            inputs += [helper.make_tensor_value_info(w, TensorProto.FLOAT, [o, n_in],
                                                     doc_string=f"layer {i} dynamic weights from modulate.onnx"),
                       helper.make_tensor_value_info(b, TensorProto.FLOAT, [o],
                                                     doc_string=f"layer {i} dynamic bias from modulate.onnx")]
        else:
            w, b = g.const(f"W{i}", fixed[i][0]), g.const(f"b{i}", fixed[i][1])
        x = g.op("Gemm", [x, w, b], transB=1)
        if i < len(net.layers) - 1:
            x = g.act(net.activation, x)
    outputs = _head_and_command(g, x, net.output, net.out_dim, kind, threshold, docs)
    return _model(g, inputs, outputs, "hypergnc_policy_fixed" if fixed else "hypergnc_policy", metadata,
                  docs.get("graph", ""))


def int8_policy_model(qnet, kind: str, threshold: float, metadata: dict[str, str],
                      docs: dict[str, str] | None = None) -> onnx.ModelProto:
    """``policy.onnx`` of an int8 bundle in QDQ form: ``obs`` and one baked embedding's int8 weights ``Wq{i}``
    (out, in) with their per-row scales ``Wscale{i}`` (out,) and biases ``b{i}`` → ``actions``, ``raw``.

    The observation goes through the input map (normalizer and per-feature step in one Mul + Add), rounded and
    saturated to the int16 / int8 range as the device does; every layer is DequantizeLinear(weights, per-row
    scale, axis 0) into a Gemm; a hidden layer's tanh is quantized to int8 at 1/127 and dequantized again
    (QuantizeLinear / DequantizeLinear pairs). ONNX Runtime rounds half to even and divides where the device
    multiplies, so its hidden activations may differ from the bundle's by one step where a value sits on a
    rounding edge (``hypergnc verify`` holds it at its own tolerance)."""
    docs = docs or {}
    g = _Graph()
    inputs = [helper.make_tensor_value_info("obs", TensorProto.FLOAT, ["batch", qnet.obs_dim],
                                            doc_string=docs.get("obs", ""))]
    g.scope = "quantize_input"
    # floor(t + 0.5) and a clip: the device's rounding exactly (QuantizeLinear to int16 needs opset 21)
    t = g.op("Add", [g.op("Mul", ["obs", g.const("input_gain", qnet.input_gain)], name="gain"),
                     g.const("input_offset", qnet.input_offset)], name="offset")
    t = g.op("Floor", [g.op("Add", [t, g.const("half", 0.5)], name="plus_half")], name="round")
    x = g.op("Clip", [t, g.const("input_min", -qnet.input_limit - 1.0),
                      g.const("input_max", float(qnet.input_limit))], name="saturate")
    zp8 = g.name_init(numpy_helper.from_array(np.zeros((), dtype=np.int8), "int8_zero_point"))
    h_scale = g.const("hidden_scale", qnet.hidden_scale)
    for i, (o, n_in) in enumerate(qnet.shapes):
        g.scope = f"layer{i}"
        inputs += [helper.make_tensor_value_info(f"Wq{i}", TensorProto.INT8, [o, n_in],
                                                 doc_string=f"layer {i} int8 weights of the baked embedding"),
                   helper.make_tensor_value_info(f"Wscale{i}", TensorProto.FLOAT, [o],
                                                 doc_string=f"layer {i} per-output-channel weight scales"),
                   helper.make_tensor_value_info(f"b{i}", TensorProto.FLOAT, [o],
                                                 doc_string=f"layer {i} dynamic bias of the baked embedding")]
        zp_w = g.name_init(numpy_helper.from_array(np.zeros(o, dtype=np.int8), f"l{i}_weight_zero_points"))
        w = g.op("DequantizeLinear", [f"Wq{i}", f"Wscale{i}", zp_w], name="dequantize_weights", axis=0)
        x = g.op("Gemm", [x, w, f"b{i}"], transB=1)
        if i < len(qnet.shapes) - 1:
            x = g.act("tanh", x)
            q = g.op("QuantizeLinear", [x, h_scale, zp8], name="quantize")
            x = g.op("DequantizeLinear", [q, h_scale, zp8], name="dequantize")
    outputs = _head_and_command(g, x, qnet.output, qnet.out_dim, kind, threshold, docs)
    return _model(g, inputs, outputs, "hypergnc_policy_int8", metadata,
                  docs.get("graph", "hypergnc int8 policy (QDQ): int8 weights per output channel, int8 activations"))
