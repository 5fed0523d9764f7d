"""Mixed precision and compilation of the training models.

``train.precision = bf16`` runs the hidden layers of the actor and the critic (and the generators of their adaptive
layers) under ``torch.autocast(dtype=bfloat16)``: on a CPU with AMX-BF16 a [16384×256]·[256×256] product takes
1.9 ms instead of 11.2 ms. Everything whose precision shapes the learning signal stays in fp32: each model's output
layer (the critic's value head; the actor's last adaptive layer with its generator, so the Beta's α, β or the
Gaussian mean come out of an fp32 layer), the observation normalizers, the distributions and their log-probabilities
and entropies, the PPO losses, the gradients that reach the parameters (autocast keeps the parameters in fp32 and
casts on use) and Adam's state. ``auto`` picks bf16 where the hardware has native bf16 matrix units (a CPU with
AMX-BF16 or AVX512-BF16, a CUDA device with bf16) and fp32 elsewhere, where emulated bf16 would be slower.

Compilation compiles each model's *network* (the MLP or the stack of adaptive layers) rather than the whole rsl_rl
model: the rsl_rl ``MLPModel.forward`` branches on Python arguments (``stochastic_output``, masks) and hit dynamo's
recompile limit (a warning at every run; past it those frames run eagerly). The network's forward is a pure tensor
function; it compiles once per batch shape and autograd mode (rollout and minibatch). The method is replaced on the
instance, so parameter names and checkpoints are unchanged.
"""

from __future__ import annotations

import contextlib

import torch
from torch import nn

from hypergnc.errors import ConfigError

PRECISIONS = ("fp32", "bf16", "auto")


def native_bf16(device: str | torch.device) -> bool:
    """Whether bf16 matrix products are native (fast) on this device."""
    dev = torch.device(device)
    if dev.type == "cuda":
        return torch.cuda.is_available() and torch.cuda.is_bf16_supported()
    if dev.type == "cpu":
        cpu = torch.cpu
        checks = [getattr(cpu, name, None) for name in ("_is_amx_tile_supported", "_is_avx512_bf16_supported")]
        return any(bool(check()) for check in checks if check is not None)
    return False


def resolve_precision(name: str, device: str | torch.device) -> str:
    """'fp32' or 'bf16' for a configured precision ('fp32', 'bf16' or 'auto')."""
    if name not in PRECISIONS:
        raise ConfigError(f"train.precision must be one of {', '.join(PRECISIONS)}, got {name!r}")
    if name == "auto":
        return "bf16" if native_bf16(device) else "fp32"
    return name


def autocast(device_type: str, enabled: bool):
    if not enabled:
        return contextlib.nullcontext()
    return torch.autocast(device_type=device_type, dtype=torch.bfloat16)


def _sequential_forward(seq: nn.Sequential, device_type: str, bf16: bool):
    mods = list(seq)
    # everything from the output layer on (the last Linear and e.g. the Beta head's Unflatten) runs in fp32
    out = max(i for i, m in enumerate(mods) if isinstance(m, nn.Linear))
    hidden, tail = mods[:out], mods[out:]

    def forward(x: torch.Tensor) -> torch.Tensor:
        with autocast(device_type, bf16):
            for m in hidden:
                x = m(x)
        x = x.float()
        for m in tail:
            x = m(x)
        return x

    return forward


def networks(model: nn.Module) -> list[nn.Module]:
    """The networks inside an rsl_rl model (one MLP, one HyperMLP, or one MLP per task for the multi-critic)."""
    if hasattr(model, "critics"):
        return list(model.critics)
    return [model.mlp]


def configure(model: nn.Module, precision: str, device: str | torch.device, compile: bool) -> None:
    """Set the precision of ``model``'s networks and compile them (in place; parameters untouched)."""
    device_type = torch.device(device).type
    bf16 = precision == "bf16"
    if compile:
        # one compiled closure per network shares its code object with the others (4 critics of the multi-critic,
        # actor and critic MLPs), each compiled per batch shape and autograd mode: room for all of them
        import torch._dynamo.config as dynamo_config

        for name in ("recompile_limit", "cache_size_limit"):
            if hasattr(dynamo_config, name):
                setattr(dynamo_config, name, max(getattr(dynamo_config, name), 64))
    for net in networks(model):
        if hasattr(net, "mixed_forward"):  # a HyperMLP (train/hypernet.py, which imports this module's autocast)
            net.set_precision(device_type, bf16)
            forward = net.mixed_forward
        elif isinstance(net, nn.Sequential):
            forward = _sequential_forward(net, device_type, bf16)
        else:
            raise TypeError(f"cannot set the precision of a {type(net).__name__}")
        if compile:
            forward = torch.compile(forward, dynamic=False)
        if bf16 or compile:
            net.forward = forward
    if hasattr(getattr(model, "distribution", None), "set_compile"):
        model.distribution.set_compile(compile)
