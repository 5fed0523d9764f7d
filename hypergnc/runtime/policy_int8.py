"""The int8 policy network (tier 0, NumPy): what ``hypergnc export --quantize int8`` bakes, computed exactly as
``firmware_ref/hgnc_policy.c`` computes it on the device (``HGNC_INT8``).

An int8 bundle flies a fixed set of task embeddings (K of them, like a compact bundle): for each, every layer's
dynamic weights were formed at export (float64, from the generators) and quantized there, so the device runs no
generator and no floating-point weight arithmetic. ``weights.npz`` holds

- ``embeddings`` (K, 5): the baked embeddings;
- ``input_gain``, ``input_offset`` (obs_dim,) float32: the normalizer and the input quantization in one affine map,
  x_q = clamp(floor(obs * gain + offset + 0.5), -128, 127);
- ``input_scale`` (obs_dim,) float32: the normalized input's quantization step per observation number
  (calibrated, see ``hypergnc.export.quantize``); ``hidden_scale``: 1 / 127 (tanh is in [-1, 1]);
- per layer i: ``l{i}.qweight`` (K, out, in) int8, symmetric per output channel (row scale max|W_row| / 127;
  layer 0's W is taken with the input steps folded in, W diag(input_scale), so its input is x_q itself);
  ``l{i}.weight_scale`` (K, out) float32 (that row scale, for the ONNX graph's DequantizeLinear);
  ``l{i}.multiplier`` (K, out) float32 = row scale x the layer input's step (1 for layer 0, 1 / 127 after);
  ``l{i}.bias`` (K, out) float32 (the dynamic bias);
- ``tanh_thresholds`` (254,) float32: atanh((k + 0.5) / 127), k = -127 .. 126.

One layer: acc = Σ q_w q_x (exact integers), y = float32(acc) * multiplier + bias (two float32 roundings, no fused
multiply-add: C99 code built with -std=c99 does not contract), then a hidden layer's output is
h_q = #{thresholds < y} - 127, i.e. round(127 tanh(y)) without computing a tanh; the last layer's y is the raw
output, and the head (Beta mean or clipped Gaussian mean, binary threshold) is the float bundle's. Every step
above is either integer or one IEEE float32 operation, so this NumPy code and the C code give the same hidden
activations bit for bit; only the Beta head's expf/log1pf may differ in the last float32 digit.
"""

from __future__ import annotations

import numpy as np

from hypergnc.runtime.network import BundleFormatError, baked_embedding_index, head

LEVELS = 127  # symmetric int8: -127 .. 127 for weights and tanh outputs
TANH_THRESHOLDS = np.arctanh((np.arange(-LEVELS, LEVELS, dtype=np.float64) + 0.5) / LEVELS).astype(np.float32)


def is_int8(arrays) -> bool:
    return "l0.qweight" in arrays


class Int8Network:
    """The int8 network of an int8 bundle; the surface ``Policy`` reads of ``Network`` (a compact network)."""

    kind = "hyper"
    compact = True  # it flies its baked embeddings only
    quantized = True
    EMBEDDING_MATCH = 1e-6

    def __init__(self, arrays: dict[str, np.ndarray], info: dict) -> None:
        try:
            self.activation = info["activation"]
            self.output = info["output"]
            num_layers = int(info["num_layers"])
        except KeyError as exc:
            raise BundleFormatError(f"spec.json: network.{exc.args[0]} missing") from None
        self.generator_activation = info.get("generator_activation", "elu")
        if self.activation != "tanh":
            raise BundleFormatError(f"spec.json: an int8 network has tanh hidden layers, got {self.activation!r}")
        if self.output not in ("beta", "gaussian"):
            raise BundleFormatError("spec.json: network.output must be 'beta' or 'gaussian'")

        def get(key, dtype):
            if key not in arrays:
                raise BundleFormatError(f"weights.npz: array {key!r} missing")
            a = np.asarray(arrays[key])
            if a.dtype != dtype:
                raise BundleFormatError(f"weights.npz: {key} must be {np.dtype(dtype).name}, got {a.dtype}")
            return a

        self.embeddings = get("embeddings", np.float64)
        if self.embeddings.ndim != 2 or self.embeddings.shape[0] < 1 or self.embeddings.shape[1] != 5:
            raise BundleFormatError(f"weights.npz: embeddings must be (K >= 1, 5), got {self.embeddings.shape}")
        k = self.embeddings.shape[0]
        self.input_gain = get("input_gain", np.float32)
        self.input_offset = get("input_offset", np.float32)
        self.input_scale = get("input_scale", np.float32)
        self.input_bits = int(get("input_bits", np.int32))
        if self.input_bits not in (8, 16):
            raise BundleFormatError(f"weights.npz: input_bits must be 8 or 16, got {self.input_bits}")
        self.input_limit = (1 << (self.input_bits - 1)) - 1
        self.hidden_scale = float(get("hidden_scale", np.float32))
        self.thresholds = get("tanh_thresholds", np.float32)
        if self.thresholds.shape != (2 * LEVELS,) or not np.all(np.diff(self.thresholds) > 0):
            raise BundleFormatError(f"weights.npz: tanh_thresholds must be {2 * LEVELS} increasing numbers")
        # per layer: int8 weights (K, out, in), float32 row scales, multipliers and biases (K, out)
        self.qweight: list[np.ndarray] = []
        self.weight_scale: list[np.ndarray] = []
        self.multiplier: list[np.ndarray] = []
        self.bias: list[np.ndarray] = []
        prev = None
        for i in range(num_layers):
            q = get(f"l{i}.qweight", np.int8)
            if q.ndim != 3 or q.shape[0] != k or (prev is not None and q.shape[2] != prev):
                raise BundleFormatError(f"weights.npz: l{i}.qweight must be ({k}, out, {prev or 'in'}), got {q.shape}")
            o = q.shape[1]
            if (q == -128).any():
                raise BundleFormatError(f"weights.npz: l{i}.qweight holds -128 (symmetric int8 is -127 .. 127)")
            for name, store in (("weight_scale", self.weight_scale), ("multiplier", self.multiplier),
                                ("bias", self.bias)):
                a = get(f"l{i}.{name}", np.float32)
                if a.shape != (k, o):
                    raise BundleFormatError(f"weights.npz: l{i}.{name} must be ({k}, {o}), got {a.shape}")
                store.append(a)
            self.qweight.append(q)
            prev = o
        self.obs_dim = self.qweight[0].shape[2]
        self.out_dim = self.qweight[-1].shape[1]
        for name in ("input_gain", "input_offset", "input_scale"):
            if getattr(self, name).shape != (self.obs_dim,):
                raise BundleFormatError(f"weights.npz: {name} must be ({self.obs_dim},)")
        self.shapes = [q.shape[1:] for q in self.qweight]
        # int64 copies: the dot products are exact (|acc| <= 128 * 127 * in < 2^31)
        self._q64 = [q.astype(np.int64) for q in self.qweight]

    @property
    def num_layers(self) -> int:
        return len(self.qweight)

    def embedding_index(self, e: np.ndarray) -> int:
        """The row of the baked embedding equal to ``e``; ValueError for any other embedding."""
        return baked_embedding_index(self.embeddings, e, self.EMBEDDING_MATCH, "int8")

    def quantize_input(self, obs: np.ndarray) -> np.ndarray:
        """x_q (B, obs_dim) int64 of float observations (B, obs_dim), as the C code (float32 steps)."""
        o = np.asarray(obs, dtype=np.float32)
        with np.errstate(over="ignore", invalid="ignore"):
            t = o * self.input_gain
            t = t + self.input_offset
            t = np.floor(t + np.float32(0.5))
        lo, hi = -self.input_limit - 1, self.input_limit
        return np.clip(np.nan_to_num(t, nan=0.0, posinf=hi, neginf=lo), lo, hi).astype(np.int64)

    def raw(self, k: int, obs: np.ndarray, hidden: list | None = None) -> np.ndarray:
        """The last layer's float32 output (B, out) for baked embedding ``k``; ``hidden`` collects each hidden
        layer's int8 activations (the C parity tests compare them)."""
        x = self.quantize_input(np.atleast_2d(obs))
        last = self.num_layers - 1
        for i, q in enumerate(self._q64):
            acc = x @ q[k].T
            y = acc.astype(np.float32) * self.multiplier[i][k]
            y = y + self.bias[i][k]
            if i == last:
                return y
            x = np.searchsorted(self.thresholds, y, side="left").astype(np.int64) - LEVELS
            if hidden is not None:
                hidden.append(x)
        raise AssertionError("unreachable")

    def act(self, k: int, obs: np.ndarray, kind: str = "continuous", threshold: float = 0.5) -> np.ndarray:
        """Thruster commands (B, num_thrusters), float64 (the head in float64 of the float32 raw output)."""
        return head(self.raw(k, obs).astype(np.float64), self.output, kind, threshold)
