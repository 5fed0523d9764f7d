"""Flight runtime (tier 0: NumPy only; ONNX Runtime optional)."""

from hypergnc.bundle import BundleError
from hypergnc.runtime.policy import ENGINES, Policy, load_golden, validate_embedding

__all__ = ["ENGINES", "BundleError", "Policy", "load_golden", "validate_embedding"]
