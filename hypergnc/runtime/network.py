"""The exported policy network in NumPy (tier 0): embedding → dynamic weights, observation → thruster command.

``weights.npz`` holds, per layer i, the base ``l{i}.weight`` (out, in) and ``l{i}.bias``, and for a hypernet its
generator ``l{i}.gen{j}.weight/bias`` and rank-1 heads ``l{i}.heads.weight/bias``; plus the observation normalizer
``norm_mean``, ``norm_std``, ``norm_eps`` (rsl_rl: (x − mean) / (std + eps)). ``spec.network`` says how to
read them. The formulas are those of ``hypergnc.train.hypernet`` (W_dyn = W ∘ (1 + s q kᵀ) + s q' k'ᵀ, ...).

A *compact* hypernet bundle (``hypergnc export --embeddings validated``) has no generators: ``embeddings`` (K, 5)
and per layer ``l{i}.vectors`` (K, 3 out + 2 in): for each of its K baked embeddings the weight heads' four rank-1
vectors (q_ws, k_ws, q_wa, k_wa) and the dynamic bias b_dyn itself (out numbers instead of 2 out + 2 head values);
it flies those embeddings only.
"""

from __future__ import annotations

import io
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from hypergnc.errors import UserError


def _elu(x: np.ndarray) -> np.ndarray:
    return np.where(x > 0, x, np.expm1(np.minimum(x, 0.0)))


ACTIVATIONS: dict[str, Callable[[np.ndarray], np.ndarray]] = {
    "tanh": np.tanh,
    "elu": _elu,
    "relu": lambda x: np.maximum(x, 0.0),
    "identity": lambda x: x,
}


class BundleFormatError(UserError, ValueError):
    pass


@dataclass
class Layer:
    weight: np.ndarray  # (out, in)
    bias: np.ndarray  # (out,)
    gen: list[tuple[np.ndarray, np.ndarray]]  # generator layers (weight (h, d), bias (h,))
    heads_weight: np.ndarray | None  # (8 vectors total, h)
    heads_bias: np.ndarray | None

    @property
    def shape(self) -> tuple[int, int]:
        return self.weight.shape


def check_finite(arrays: dict[str, np.ndarray]) -> None:
    """BundleFormatError for the first float array of a weights archive that holds a NaN or an infinity."""
    for name, a in arrays.items():
        if a.dtype.kind in "fc" and not np.isfinite(a).all():
            raise BundleFormatError(f"weights.npz: {name} holds {int((~np.isfinite(a)).sum())} non-finite "
                                    "value(s); a policy with them would command NaN")


def baked_embedding_index(embeddings: np.ndarray, e, tol: float, variant: str) -> int:
    """The row of ``embeddings`` (a compact or int8 bundle's baked ones) equal to ``e`` within ``tol`` per number;
    BundleFormatError (a ValueError) naming the baked ones for any other embedding."""
    d = np.abs(embeddings - np.asarray(e, dtype=np.float64)).max(axis=1)
    k = int(np.argmin(d))
    if d[k] > tol:
        baked = "; ".join(", ".join(f"{x:g}" for x in row) for row in embeddings)
        raise BundleFormatError(f"embedding {tuple(float(x) for x in e)} is not baked into this {variant} bundle; "
                                f"it flies only [{baked}]")
    return k


class Network:
    def __init__(self, arrays: dict[str, np.ndarray], info: dict) -> None:
        try:
            self.kind = info["kind"]
            self.activation = info["activation"]
            self.generator_activation = info.get("generator_activation", "elu")
            self.scale = float(info.get("head_scale", 1.0))
            self.output = info["output"]
            num_layers = int(info["num_layers"])
        except KeyError as exc:
            raise BundleFormatError(f"spec.json: network.{exc.args[0]} missing") from None
        if self.kind not in ("hyper", "mlp"):
            raise BundleFormatError(f"spec.json: network.kind must be 'hyper' or 'mlp', got {self.kind!r}")
        if self.output not in ("beta", "gaussian"):
            raise BundleFormatError("spec.json: network.output must be 'beta' or 'gaussian'")
        for name in (self.activation, self.generator_activation):
            if name not in ACTIVATIONS:
                raise BundleFormatError(f"spec.json: unknown activation {name!r}")

        def get(key):
            if key not in arrays:
                raise BundleFormatError(f"weights.npz: array {key!r} missing")
            return np.asarray(arrays[key], dtype=np.float64)

        self.compact = self.kind == "hyper" and "embeddings" in arrays
        self.embeddings: np.ndarray | None = get("embeddings") if self.compact else None
        self.vectors: list[np.ndarray] = []
        self.layers: list[Layer] = []
        for i in range(num_layers):
            gen = []
            j = 0
            while f"l{i}.gen{j}.weight" in arrays:
                gen.append((get(f"l{i}.gen{j}.weight"), get(f"l{i}.gen{j}.bias")))
                j += 1
            hyper = self.kind == "hyper" and not self.compact
            if self.compact:
                self.vectors.append(get(f"l{i}.vectors"))
            self.layers.append(Layer(get(f"l{i}.weight"), get(f"l{i}.bias"), gen,
                                     get(f"l{i}.heads.weight") if hyper else None,
                                     get(f"l{i}.heads.bias") if hyper else None))
        self.norm_mean = get("norm_mean")
        self.norm_std = get("norm_std")
        self.norm_eps = float(get("norm_eps"))
        self.obs_dim = self.layers[0].shape[1]
        self.out_dim = self.layers[-1].shape[0]
        if self.norm_mean.shape != (self.obs_dim,) or self.norm_std.shape != (self.obs_dim,):
            raise BundleFormatError(f"weights.npz: normalizer size does not match the first layer ({self.obs_dim})")
        if self.compact:
            self._check_compact()
        elif self.kind == "hyper":
            self._stack_generators()

    def _check_compact(self) -> None:
        embeddings = self._baked()
        k = embeddings.shape[0] if embeddings.ndim == 2 else 0
        if k == 0 or embeddings.shape[1] != 5:
            raise BundleFormatError(f"weights.npz: embeddings must be (K >= 1, 5), got {embeddings.shape}")
        self._head_slices = []
        for i, (layer, vec) in enumerate(zip(self.layers, self.vectors)):
            o, n = layer.shape
            if vec.shape != (k, 3 * o + 2 * n):
                raise BundleFormatError(f"weights.npz: l{i}.vectors must be ({k}, {3 * o + 2 * n}), got {vec.shape}")
            cuts = np.cumsum([0, o, n, o, n, o])
            self._head_slices.append([slice(int(a), int(b)) for a, b in zip(cuts[:-1], cuts[1:])])

    EMBEDDING_MATCH = 1e-6  # a compact bundle's embedding matches a baked one within this per number (float32 input)

    def embedding_index(self, e: np.ndarray) -> int:
        """The row of a compact bundle's baked embedding equal to ``e``; ValueError for any other embedding."""
        return baked_embedding_index(self._baked(), e, self.EMBEDDING_MATCH, "compact")

    def _baked(self) -> np.ndarray:
        """A compact bundle's baked embeddings (K, 5); only compact networks are asked."""
        assert self.embeddings is not None, "not a compact network"
        return self.embeddings

    def _stack_generators(self) -> None:
        """Every layer's first generator layer reads the same embedding: stack them into one matrix (one matmul
        instead of one per layer); deeper layers stay per layer (a block-diagonal stack would be 2/3 zeros)."""
        if any(not layer.gen for layer in self.layers):
            raise BundleFormatError("weights.npz: every adaptive layer needs a generator")
        self._gen0 = (np.vstack([layer.gen[0][0] for layer in self.layers]),
                      np.concatenate([layer.gen[0][1] for layer in self.layers]))
        # Slices instead of np.split (5 µs a call): set_embedding is a flight-time operation.
        edges = np.cumsum([0] + [layer.gen[0][0].shape[0] for layer in self.layers])
        self._gen0_slices = [slice(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:])]
        self._head_slices = []
        for layer in self.layers:
            o, i = layer.shape
            cuts = np.cumsum([0, o, i, o, i, o, 1, o, 1])
            self._head_slices.append([slice(int(a), int(b)) for a, b in zip(cuts[:-1], cuts[1:])])

    @classmethod
    def from_npz_bytes(cls, data: bytes, info: dict) -> Network:
        try:
            with np.load(io.BytesIO(data), allow_pickle=False) as npz:
                arrays = {k: npz[k] for k in npz.files}
        except Exception as exc:  # noqa: BLE001 - any malformed archive
            raise BundleFormatError(f"weights.npz: cannot read ({exc})") from None
        check_finite(arrays)
        return cls(arrays, info)

    def head_vectors(self, layer: Layer, e: np.ndarray) -> list[np.ndarray]:
        h = e
        act = ACTIVATIONS[self.generator_activation]
        for w, b in layer.gen:
            h = act(w @ h + b)
        flat = layer.heads_weight @ h + layer.heads_bias
        o, i = layer.shape
        sizes = [o, i, o, i, o, 1, o, 1]
        return np.split(flat, np.cumsum(sizes)[:-1])

    def all_head_vectors(self, e: np.ndarray) -> list[list[np.ndarray]]:
        """Every layer's eight head vectors through the stacked generators (same numbers as head_vectors)."""
        act = ACTIVATIONS[self.generator_activation]
        first = act(self._gen0[0] @ e + self._gen0[1])
        out = []
        for layer, sl, cuts in zip(self.layers, self._gen0_slices, self._head_slices):
            h = first[sl]
            for w, b in layer.gen[1:]:
                h = act(w @ h + b)
            flat = layer.heads_weight @ h + layer.heads_bias
            out.append([flat[c] for c in cuts])
        return out

    def modulate(self, embedding: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
        """Dynamic (W, b) of every layer for one embedding (5,). Plain MLPs return their weights."""
        e = np.asarray(embedding, dtype=np.float64)
        if self.kind == "mlp":
            return [(layer.weight, layer.bias) for layer in self.layers]
        if self.compact:
            k = self.embedding_index(e)
            out = []
            for layer, vec, cuts in zip(self.layers, self.vectors, self._head_slices):
                q_ws, k_ws, q_wa, k_wa, b_dyn = (vec[k, c] for c in cuts)
                s = self.scale
                out.append((layer.weight * (1.0 + s * np.outer(q_ws, k_ws)) + s * np.outer(q_wa, k_wa), b_dyn))
            return out
        out = []
        for layer, vectors in zip(self.layers, self.all_head_vectors(e)):
            q_ws, k_ws, q_wa, k_wa, q_bs, k_bs, q_ba, k_ba = vectors
            s = self.scale
            w = layer.weight * (1.0 + s * np.outer(q_ws, k_ws)) + s * np.outer(q_wa, k_wa)
            b = layer.bias * (1.0 + s * q_bs * k_bs) + s * q_ba * k_ba
            out.append((w, b))
        return out

    def forward(self, obs: np.ndarray, dynamic: list[tuple[np.ndarray, np.ndarray]], kind: str = "continuous",
                threshold: float = 0.5) -> np.ndarray:
        """Reference forward (batched, float64): obs (B, obs_dim) → thruster commands (B, num_thrusters)."""
        x = (np.asarray(obs, dtype=np.float64) - self.norm_mean) / (self.norm_std + self.norm_eps)
        act = ACTIVATIONS[self.activation]
        for k, (w, b) in enumerate(dynamic):
            x = x @ w.T + b
            if k < len(dynamic) - 1:
                x = act(x)
        return head(x, self.output, kind, threshold)


def softplus(x: np.ndarray) -> np.ndarray:
    return np.logaddexp(0.0, x)


def head(raw: np.ndarray, output: str, kind: str, threshold: float) -> np.ndarray:
    """Deterministic thruster command from the last layer's output (B, out)."""
    if output == "beta":
        n = raw.shape[-1] // 2
        alpha = softplus(raw[..., :n]) + 1.0
        beta = softplus(raw[..., n:]) + 1.0
        cmd = alpha / (alpha + beta)
    else:
        cmd = np.clip(raw, 0.0, 1.0)
    if kind == "binary":
        cmd = (cmd > threshold).astype(cmd.dtype)
    return cmd
