"""``hypergnc.runtime.Policy``: fly an exported bundle with NumPy (default) or ONNX Runtime, no torch.

    policy = Policy.load("models/floating_platform/bundle")     # manifest checked first
    policy.set_embedding([1, 1, 0, 1, 0])                         # recomputes dynamic weights only on change
    command = policy.act(obs)                                     # thruster command per the spec

The NumPy engine folds the observation normalizer into the first layer and the biases into augmented weight
matrices when the embedding changes, so ``act`` is one dot product and one activation per layer on preallocated
buffers. ``act`` raises ``ValueError`` on a wrongly shaped or non-finite observation; the daemon decides the
failsafe.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from hypergnc.bundle import BundleError, read_verified
from hypergnc.bundle import bundle_dir as resolve_bundle_dir
from hypergnc.runtime.network import ACTIVATIONS, BundleFormatError, Network, check_finite
from hypergnc.spec import EMBEDDING_DIMS, PolicySpec, SpecError, validate_embedding

if TYPE_CHECKING:
    from hypergnc.runtime.policy_int8 import Int8Network

ENGINES = ("numpy", "onnxruntime")


class Policy:
    def __init__(self, spec: PolicySpec, network: Network | Int8Network, manifest: dict, files: dict[str, bytes],
                 engine: str = "numpy", bundle_dir: Path | None = None) -> None:
        if engine not in ENGINES:
            raise ValueError(f"engine must be one of {ENGINES}, got {engine!r}")
        self.spec = spec
        self.network = network
        self.manifest = manifest
        self.engine = engine
        self.bundle_dir = bundle_dir
        self.obs_dim = spec.obs_dim
        if network.obs_dim != self.obs_dim:
            raise BundleFormatError(f"weights.npz: first layer takes {network.obs_dim} inputs, spec.json says "
                                    f"{self.obs_dim}")
        self.num_actions = spec.action.num_thrusters
        self.binary = spec.action.kind == "binary"
        self.threshold = spec.action.threshold
        self.embedding: np.ndarray | None = None
        self._blend: tuple[np.ndarray, np.ndarray, int, int] | None = None
        self.embedding_updates = 0  # how many times the dynamic weights were recomputed
        self._act_fn = ACTIVATIONS[network.activation]
        self._tanh = network.activation == "tanh"
        self._ort: Any = None  # an onnxruntime.InferenceSession (the package has no type information)
        self.quantized = getattr(network, "quantized", False)  # an int8 bundle (hypergnc.runtime.policy_int8)
        self._k = 0
        if engine == "onnxruntime":
            self._init_ort(files)
        default = spec.tasks[0].embedding_mean() if spec.tasks else (1.0,) * len(EMBEDDING_DIMS)
        if network.compact:  # it flies its baked embeddings only
            assert network.embeddings is not None  # a compact network has them
            default = tuple(network.embeddings[0])
        self.set_embedding(default)

    # ------------------------------------------------------------------ loading
    @classmethod
    def load(cls, bundle_dir: str | Path, engine: str = "numpy", key: bytes | None = None) -> Policy:
        bundle_dir = resolve_bundle_dir(bundle_dir)
        manifest, files = read_verified(bundle_dir, required=("spec.json", "weights.npz", "policy.onnx"), key=key)
        try:
            spec = PolicySpec.from_json(files["spec.json"].decode())
        except SpecError as exc:
            raise BundleError(f"{bundle_dir / 'spec.json'}: {exc}") from None
        if spec.network is None:
            raise BundleError(f"{bundle_dir / 'spec.json'}: network missing (not an exported bundle)")
        info = dataclasses.asdict(spec.network)
        try:
            network = _network(files["weights.npz"], info)
        except BundleFormatError as exc:
            raise BundleError(f"{bundle_dir}: {exc}") from None
        return cls(spec, network, manifest, files, engine, bundle_dir)

    # ------------------------------------------------------------------ embedding
    def set_embedding(self, embedding, blend_steps: int = 0) -> bool:
        """Switch the mission embedding. Returns True if the dynamic weights were recomputed.

        ``blend_steps`` > 0 moves linearly from the current to the new embedding over that many ``act`` calls
        (weights recomputed each of those steps), instead of switching at once.
        """
        e = validate_embedding(embedding)
        if blend_steps < 0:
            raise ValueError(f"blend_steps must be >= 0, got {blend_steps}")
        if blend_steps and self.embedding is not None and not np.array_equal(e, self.embedding):
            if self.network.compact:
                raise ValueError(f"a {'int8' if self.quantized else 'compact'} bundle flies its baked embeddings "
                                 "only: it cannot blend between them (blend_steps=0)")
            self._blend = (self.embedding.copy(), e, 0, int(blend_steps))
            return False
        self._blend = None
        if self.embedding is not None and np.array_equal(e, self.embedding):
            return False
        self._apply(e)
        return True

    def _apply(self, e: np.ndarray) -> None:
        net = self.network
        if self.quantized:
            assert not isinstance(net, Network)  # an Int8Network
            self._k = net.embedding_index(e)  # ValueError (weights kept) for one it did not bake
            if self.engine == "onnxruntime":
                k = self._k
                self._prepare_ort([(net.qweight[i][k], net.weight_scale[i][k], net.bias[i][k])
                                   for i in range(net.num_layers)])
            else:
                self._out = np.empty(net.out_dim)
                self._sp = np.empty(net.out_dim)
                self._den = np.empty(self.num_actions)
                self._cmd = np.empty(self.num_actions)
            self.embedding = e.copy()
            self.embedding_updates += 1
            return
        assert isinstance(net, Network)
        dyn = net.modulate(e)
        if self.engine == "numpy":
            self._prepare_numpy(net, dyn)
        else:
            self._prepare_ort(dyn)
        self.embedding = e.copy()
        self.embedding_updates += 1

    def _prepare_numpy(self, net: Network, dyn: list[tuple[np.ndarray, np.ndarray]]) -> None:
        inv = 1.0 / (net.norm_std + net.norm_eps)
        self._mats = []
        self._bufs = []
        for i, (w, b) in enumerate(dyn):
            if i == 0:  # fold (x - mean) * inv into the first layer
                w = w * inv
                b = b - w @ net.norm_mean
            self._mats.append(np.ascontiguousarray(np.vstack([w.T, b[None, :]])))  # (in + 1, out)
        for w, _ in dyn:
            self._bufs.append(np.ones(w.shape[1] + 1))  # last entry stays 1: the bias row
        self._out = np.empty(dyn[-1][0].shape[0])
        n = self.num_actions
        self._sp = np.empty(dyn[-1][0].shape[0])
        self._den = np.empty(n)
        self._cmd = np.empty(n)
        self._forward = self._make_forward()

    def _make_forward(self):
        """The hidden layers as a closure over local names: Python attribute lookups were ~40% of act()."""
        dot, isfinite = np.dot, math.isfinite
        act = np.tanh if self._tanh else None
        act_fn = self._act_fn
        x0 = self._bufs[0]
        hidden = [(m, self._bufs[i + 1][:-1], self._bufs[i + 1]) for i, m in enumerate(self._mats[:-1])]
        last, out = self._mats[-1], self._out

        def forward(obs: np.ndarray) -> bool:
            x0[:-1] = obs
            # x·x is inf or nan exactly when an entry is (or |x| > 1e154, garbage all the same): one cheap call.
            if not isfinite(dot(x0, x0)):
                return False
            x = x0
            for m, h, nxt in hidden:
                dot(x, m, out=h)
                if act is not None:
                    act(h, out=h)
                else:
                    h[:] = act_fn(h)
                x = nxt
            dot(x, last, out=out)
            return True

        return forward

    # ------------------------------------------------------------------ acting
    def act(self, obs) -> np.ndarray:
        """Thruster command (num_thrusters,) for one observation (obs_dim,)."""
        if self._blend is not None:
            start, target, k, total = self._blend
            k += 1
            self._apply(start + (target - start) * (k / total))
            self._blend = None if k >= total else (start, target, k, total)
        obs = np.asarray(obs, dtype=np.float64)
        if obs.shape != (self.obs_dim,):
            raise ValueError(f"observation must have shape ({self.obs_dim},), got {obs.shape}")
        if self.engine == "onnxruntime":
            return self._act_ort(obs)
        if self.quantized:
            if not np.isfinite(obs).all():
                bad = [s.name for s in self.spec.obs_slots if not np.isfinite(obs[s.offset : s.offset + s.size]).all()]
                raise ValueError(f"observation is not finite (slots: {', '.join(bad)})")
            net = self.network
            assert not isinstance(net, Network)  # an Int8Network
            self._out[:] = net.raw(self._k, obs[None])[0]
        elif not self._forward(obs):
            bad = [s.name for s in self.spec.obs_slots if not np.isfinite(obs[s.offset : s.offset + s.size]).all()]
            raise ValueError(f"observation is not finite (slots: {', '.join(bad) or 'values beyond 1e154'})")
        raw = self._out
        if not math.isfinite(np.dot(raw, raw)):  # inf/NaN weights (or |out| > 1e154): never thresholded into a fire
            raise ValueError("policy output is not finite (non-finite or exploding weights); command refused")
        cmd = self._cmd
        if self.network.output == "beta":
            n = self.num_actions
            sp = self._sp
            np.logaddexp(0.0, raw, out=sp)
            sp += 1.0  # alpha, beta = softplus + 1
            np.add(sp[:n], sp[n:], out=self._den)
            np.divide(sp[:n], self._den, out=cmd)
        elif self.binary:
            # clip to [0, 1] then "> threshold" (0 < threshold < 1) is just "> threshold" (np.clip costs ~2 µs).
            return (raw > self.threshold).astype(np.float64)
        else:
            np.minimum(raw, 1.0, out=cmd)
            np.maximum(cmd, 0.0, out=cmd)
        if self.binary:
            return (cmd > self.threshold).astype(np.float64)
        return cmd.copy()

    def act_raw(self, obs) -> np.ndarray:
        """The command before binary thresholding (equal to ``act`` for continuous robots)."""
        binary, self.binary = self.binary, False
        try:
            return self.act(obs)
        finally:
            self.binary = binary

    # ------------------------------------------------------------------ onnxruntime engine
    def _init_ort(self, files: dict[str, bytes]) -> None:
        try:
            import onnxruntime as ort
        except ImportError:
            raise ValueError("engine 'onnxruntime' needs the onnxruntime package (pip install hypergnc[export])") \
                from None
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = 1
        opts.inter_op_num_threads = 1
        opts.add_session_config_entry("session.intra_op.allow_spinning", "0")
        opts.log_severity_level = 3
        # Load the verified bytes themselves (hash, then load the same bytes).
        self._ort = ort.InferenceSession(files["policy.onnx"], opts, providers=["CPUExecutionProvider"])
        self._ort_mod = None
        if "modulate.onnx" in files:
            self._ort_mod = ort.InferenceSession(files["modulate.onnx"], opts, providers=["CPUExecutionProvider"])
        self._ort_obs = np.zeros((1, self.obs_dim), dtype=np.float32)
        self._ort_actions = np.zeros((1, self.num_actions), dtype=np.float32)
        self._ort_raw = np.zeros((1, self.num_actions), dtype=np.float32)
        self._ort_module = ort

    def modulate_onnx(self, e) -> dict[str, np.ndarray]:
        """The dynamic weights from modulate.onnx (float32), for consumers and checks of the pure-ONNX path."""
        if self._ort_mod is None:
            raise ValueError("this bundle has no modulate.onnx (plain MLP policy)")
        outs = self._ort_mod.run(None, {"embedding": np.asarray(e, np.float32).reshape(1, -1)})
        return dict(zip([o.name for o in self._ort_mod.get_outputs()], outs))

    def _prepare_ort(self, layers: Sequence[tuple[np.ndarray, ...]]) -> None:
        """``layers``: (W, b) per float layer, (int8 W, its row scales, b) per int8 layer."""
        ort = self._ort_module
        # The dynamic weights come from the float64 NumPy modulation (once per embedding change): the float32
        # modulate.onnx graph adds ~1e-5 of rounding on a trained policy; policy.onnx then runs in float32.
        dyn = {}
        for i, layer in enumerate(layers):
            if self.quantized:  # int8 weights, their per-row scales, the bias
                dyn[f"Wq{i}"], dyn[f"Wscale{i}"], dyn[f"b{i}"] = layer
            else:
                dyn[f"W{i}"], dyn[f"b{i}"] = layer
        binding = self._ort.io_binding()
        self._ort_keep = {}
        binding.bind_ortvalue_input("obs", ort.OrtValue.ortvalue_from_numpy(self._ort_obs))
        for name, value in dyn.items():
            arr = np.ascontiguousarray(value, dtype=np.int8 if name.startswith("Wq") else np.float32)
            self._ort_keep[name] = arr
            binding.bind_ortvalue_input(name, ort.OrtValue.ortvalue_from_numpy(arr))
        binding.bind_ortvalue_output("actions", ort.OrtValue.ortvalue_from_numpy(self._ort_actions))
        binding.bind_ortvalue_output("raw", ort.OrtValue.ortvalue_from_numpy(self._ort_raw))
        self._ort_binding = binding

    def _act_ort(self, obs: np.ndarray) -> np.ndarray:
        if not math.isfinite(obs.sum()):
            bad = [s.name for s in self.spec.obs_slots if not np.isfinite(obs[s.offset : s.offset + s.size]).all()]
            raise ValueError(f"observation is not finite (slots: {', '.join(bad)})")
        self._ort_obs[0] = obs
        self._ort.run_with_iobinding(self._ort_binding)
        if not np.isfinite(self._ort_raw).all():
            raise ValueError("policy output is not finite (non-finite or exploding weights); command refused")
        out = self._ort_actions if self.binary else self._ort_raw
        return out[0].astype(np.float64)

    # ------------------------------------------------------------------ info
    def describe(self) -> str:
        s = self.spec
        return (f"{s.robot} policy ({s.method or '?'}, iteration {'?' if s.iteration is None else s.iteration}), "
                f"{s.obs_dim} observations -> {s.action.num_thrusters} {s.action.kind} thrusters at "
                f"{1 / s.control_dt:.0f} Hz, engine {self.engine}")


def _network(data: bytes, info: dict):
    """``Network`` of a float bundle's weights.npz, ``Int8Network`` of an int8 bundle's."""
    import io

    from hypergnc.runtime.policy_int8 import Int8Network, is_int8

    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as npz:
            names = npz.files
            if not is_int8(names):
                return Network.from_npz_bytes(data, info)
            arrays = {k: npz[k] for k in names}
    except BundleFormatError:
        raise
    except Exception as exc:  # noqa: BLE001 - any malformed archive
        raise BundleFormatError(f"weights.npz: cannot read ({exc})") from None
    check_finite(arrays)
    return Int8Network(arrays, info)


def load_golden(bundle_dir: str | Path) -> dict[str, np.ndarray]:
    _, files = read_verified(bundle_dir, required=("golden.npz",))
    import io

    with np.load(io.BytesIO(files["golden.npz"]), allow_pickle=False) as npz:
        return {k: npz[k] for k in npz.files}


__all__ = ["ENGINES", "BundleError", "Policy", "load_golden", "validate_embedding"]
