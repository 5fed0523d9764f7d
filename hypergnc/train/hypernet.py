"""Context-aware weight modulation: the adaptive linear layer and the hypernetwork MLP [paper §Methodology].

Every adaptive layer has a base weight W (d_out × d_in) and bias b, and its own generator MLP fed the raw 5-D
semantic embedding e. Four rank-1 heads read the generator features h(e):

    W_dyn = W ∘ (1 + q_ws k_wsᵀ) + q_wa k_waᵀ,        b_dyn = b ∘ (1 + q_bs k_bs) + q_ba k_ba,

with queries q ∈ R^{d_out}, keys k ∈ R^{d_in} for weights and scalar keys for biases.

Choices where the paper (§Context-Aware Weight Modulation) and the authors' code (snt-spacer/Hyper-GNC) differ:
- Scaling: the reference's (no 1/√d_out). The paper's 1/√d_out was an option never on in a shipped model and is
  gone (its record: docs/learning.md); the exported spec keeps ``head_scale`` = 1 for the format.
- "+1 on the scale outputs" is the 1 in (1 + Ψ_scale): with key/query maps N(0, 1e-4) and zero biases every Ψ
  starts ≈ 0, so the layer starts as its base network (stable initialization).
- Generator: (64, 64) ELU, the reference's final configs (the paper's text says 32 neurons; configurable).

Training never builds per-sample matrices; it uses the rank-1 identity
    (W ∘ q kᵀ) z = q ∘ (W (k ∘ z)),   (q kᵀ) z = q (k · z),
so a batch costs two matmuls with W plus vector work. ``materialize(e)`` returns W_dyn, b_dyn for one embedding
(deployment computes them once per embedding change).
"""

from __future__ import annotations

import math

import torch
from torch import nn

from hypergnc.errors import ConfigError

HEAD_INIT_STD = 1e-4  # key/query map weight std [paper]


def activation(name: str) -> nn.Module:
    table = {"elu": nn.ELU, "tanh": nn.Tanh, "relu": nn.ReLU, "identity": nn.Identity}
    if name not in table:
        raise ConfigError(f"unknown activation {name!r}; choose from {', '.join(table)}")
    return table[name]()


class Generator(nn.Module):
    """Embedding → features. Shape: (B, embedding_dim) → (B, hidden[-1])."""

    def __init__(self, embedding_dim: int, hidden: tuple[int, ...], act: str = "elu") -> None:
        super().__init__()
        layers: list[nn.Module] = []
        d = embedding_dim
        for h in hidden:
            layers += [nn.Linear(d, h), activation(act)]
            d = h
        self.net = nn.Sequential(*layers)
        self.out_dim = d

    def forward(self, e: torch.Tensor) -> torch.Tensor:
        return self.net(e)


class AdaptiveLinear(nn.Module):
    scale = 1.0  # the heads' output scale, as exported (``spec.network.head_scale``): the reference's, no 1/√d_out

    def __init__(self, in_features: int, out_features: int, embedding_dim: int = 5,
                 generator_hidden: tuple[int, ...] = (64, 64), generator_activation: str = "elu") -> None:
        super().__init__()
        self.in_features = in_features
        self.out_features = out_features
        base = nn.Linear(in_features, out_features)  # PyTorch's default init for the base network
        self.weight = nn.Parameter(base.weight.detach().clone())
        self.bias = nn.Parameter(base.bias.detach().clone())
        self.generator = Generator(embedding_dim, tuple(generator_hidden), generator_activation)
        # One linear map produces all eight head vectors: q_ws, k_ws, q_wa, k_wa (out, in, out, in),
        # q_bs, k_bs, q_ba, k_ba (out, 1, out, 1).
        o, i = out_features, in_features
        self._split = (o, i, o, i, o, 1, o, 1)
        self.heads = nn.Linear(self.generator.out_dim, sum(self._split))
        nn.init.normal_(self.heads.weight, std=HEAD_INIT_STD)
        nn.init.zeros_(self.heads.bias)

    def head_vectors(self, e: torch.Tensor, index: torch.Tensor | None = None,
                     features: torch.Tensor | None = None) -> tuple[torch.Tensor, ...]:
        """The eight rank-1 vectors for embeddings e (B, embedding_dim) (optionally gathered by ``index``);
        ``features``: the generator's output for e, when computed already (``HyperMLP.generator_features``)."""
        out = self.heads(self.generator(e) if features is None else features)
        if index is not None:
            out = torch.index_select(out, 0, index)  # one gather for all eight vectors
        return torch.split(out, self._split, dim=-1)

    def forward(self, z: torch.Tensor, e: torch.Tensor, index: torch.Tensor | None = None,
                features: torch.Tensor | None = None) -> torch.Tensor:
        """z (B, in), e (B, embedding_dim) → (B, out), via the rank-1 identity (no per-sample matrices).

        With ``index`` (B,), e holds only the distinct embeddings (U, embedding_dim) and sample i uses e[index[i]]:
        the generator and heads then run U times instead of B times (same numbers, same gradients).
        """
        q_ws, k_ws, q_wa, k_wa, q_bs, k_bs, q_ba, k_ba = self.head_vectors(e, index, features)
        wz = z @ self.weight.T
        mod = (k_ws * z) @ self.weight.T
        out = wz + q_ws * mod + q_wa * (k_wa * z).sum(-1, keepdim=True)
        return out + self.bias * (1.0 + q_bs * k_bs) + q_ba * k_ba

    def materialize(self, e: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """W_dyn (out, in) and b_dyn (out,) for one embedding e (embedding_dim,) or (1, embedding_dim)."""
        q_ws, k_ws, q_wa, k_wa, q_bs, k_bs, q_ba, k_ba = (v.reshape(-1) for v in self.head_vectors(e.reshape(1, -1)))
        w = self.weight * (1.0 + torch.outer(q_ws, k_ws)) + torch.outer(q_wa, k_wa)
        b = self.bias * (1.0 + q_bs * k_bs) + q_ba * k_ba
        return w, b


def bucket_size(n: int, minimum: int = 64) -> int:
    """The smallest of 2^k and 3·2^(k-1) that holds ``n`` (at least ``minimum``).

    Embeddings held per episode give a different number of distinct embeddings in every minibatch; a compiled
    network (``dynamic=False``) recompiles for every new shape, which made compiled training with
    ``embedding_sampling: episode`` crawl. Padding the distinct embeddings to these sizes bounds the shapes to a
    handful (at most a third of the generator rows wasted; the generators are small next to the main layers)."""
    size = minimum
    while size < n:
        size = size * 3 // 2 if size & (size - 1) == 0 else size * 4 // 3
    return size


class HyperMLP(nn.Module):
    """A stack of adaptive layers with an activation between them; the output may be reshaped (Beta: (2, n))."""

    def __init__(self, in_dim: int, out_dim: int | list[int], hidden: tuple[int, ...], act: str = "tanh",
                 embedding_dim: int = 5, generator_hidden: tuple[int, ...] = (64, 64),
                 generator_activation: str = "elu") -> None:
        super().__init__()
        self.out_shape = list(out_dim) if isinstance(out_dim, (list, tuple)) else [out_dim]
        dims = [in_dim, *hidden, math.prod(self.out_shape)]
        self.layers = nn.ModuleList(
            AdaptiveLinear(a, b, embedding_dim, generator_hidden, generator_activation)
            for a, b in zip(dims[:-1], dims[1:])
        )
        self.act = activation(act)
        self.activation_name = act

    def forward(self, x: torch.Tensor, e: torch.Tensor, index: torch.Tensor | None = None) -> torch.Tensor:
        features = self.generator_features(e)
        for i, layer in enumerate(self.layers):
            x = layer(x, e, index, features[i])
            if i < len(self.layers) - 1:
                x = self.act(x)
        return x.reshape(*x.shape[:-1], *self.out_shape)

    def generator_features(self, e: torch.Tensor) -> list[torch.Tensor]:
        """Every layer's generator output for e (U, embedding_dim), computed together: the generators' first linear
        maps as one matrix product (their weights stacked) and each deeper one as one batched product over the
        layers. The same sums as each layer's own generator (to float rounding), in two to four kernels instead of
        four per layer: the generators run on every sample (the embedding is resampled every step) and their many
        small products were a large share of the actor's cost on CPUs without bf16 units."""
        nets = [layer.generator.net for layer in self.layers]
        linears = [[m for m in net if isinstance(m, nn.Linear)] for net in nets]
        if not linears[0]:
            return [e] * len(self.layers)  # generators without hidden layers pass e through
        act = nets[0][1]
        n, u = len(self.layers), e.shape[0]
        h = act(torch.nn.functional.linear(e, torch.cat([lin[0].weight for lin in linears]),
                                           torch.cat([lin[0].bias for lin in linears])))
        h = h.view(u, n, -1).transpose(0, 1)  # (layers, U, hidden)
        for j in range(1, len(linears[0])):
            w = torch.stack([lin[j].weight for lin in linears])  # (layers, out, in)
            b = torch.stack([lin[j].bias for lin in linears]).unsqueeze(1)
            h = act(torch.baddbmm(b, h, w.transpose(1, 2)))
        return list(h.unbind(0))

    def set_precision(self, device_type: str, bf16: bool) -> None:
        """Where ``mixed_forward`` runs the hidden layers: under bf16 autocast or not (see train/precision.py)."""
        self._device_type, self._bf16 = device_type, bf16

    def mixed_forward(self, x: torch.Tensor, e: torch.Tensor, index: torch.Tensor | None = None) -> torch.Tensor:
        """``forward`` with the hidden layers and their generators under bf16 autocast (when set) and the output
        layer, with its generator, in fp32."""
        from hypergnc.train.precision import autocast

        bf16 = getattr(self, "_bf16", False)
        if not bf16:  # the class's forward: configure() may have replaced the instance's with this one, compiled
            return HyperMLP.forward(self, x, e, index)
        with autocast(getattr(self, "_device_type", "cpu"), bf16):
            for layer in self.layers[:-1]:
                x = self.act(layer(x, e, index))
        x = self.layers[-1](x.float(), e, index)
        return x.reshape(*x.shape[:-1], *self.out_shape)

    def forward_materialized(self, x: torch.Tensor, e: torch.Tensor) -> torch.Tensor:
        """Same as forward for one shared embedding, by building W_dyn, b_dyn (reference for tests and export)."""
        for i, layer in enumerate(self.layers):
            w, b = layer.materialize(e)
            x = x @ w.T + b
            if i < len(self.layers) - 1:
                x = self.act(x)
        return x.reshape(*x.shape[:-1], *self.out_shape)

    def base_forward(self, x: torch.Tensor) -> torch.Tensor:
        """The base network alone (W, b), no modulation."""
        for i, layer in enumerate(self.layers):
            x = x @ layer.weight.T + layer.bias
            if i < len(self.layers) - 1:
                x = self.act(x)
        return x.reshape(*x.shape[:-1], *self.out_shape)
