"""rsl-rl-lib model classes: the hypernetwork actor/critic and the multi-critic baseline.

``HyperModel`` is an ``rsl_rl.models.MLPModel`` whose MLP is a ``HyperMLP``: the observation groups (normalized, as
rsl_rl does) go through adaptive layers modulated by the raw ``embedding`` observation group. With a
``BetaDistribution`` (Int-Ball2: α, β = softplus + 1, samples in [0, 1], the mean as the deterministic action) or a
``GaussianDistribution`` (Floating Platform: mean clipped to [0, 1] and thresholded on the robot) it is an actor.
"""

from __future__ import annotations

import math

import torch
from rsl_rl.models import MLPModel
from rsl_rl.modules import MLP, EmpiricalNormalization
from rsl_rl.modules.distribution import BetaDistribution
from rsl_rl.utils import resolve_class, unpad_trajectories
from tensordict import TensorDict
from torch import nn

from hypergnc.train.hypernet import HyperMLP, bucket_size


def _init_inputs(model: MLPModel, obs: TensorDict, obs_groups: dict[str, list[str]], obs_set: str,
                 obs_normalization: bool) -> None:
    """What every model here sets up as rsl_rl's MLPModel does: the groups it reads and their normalizer."""
    nn.Module.__init__(model)
    model.obs_groups, model.obs_dim = model._get_obs_dim(obs, obs_groups, obs_set)
    model.obs_normalization = obs_normalization
    model.obs_normalizer = EmpiricalNormalization(model.obs_dim) if obs_normalization else nn.Identity()


class HyperModel(MLPModel):
    def __init__(
        self,
        obs: TensorDict,
        obs_groups: dict[str, list[str]],
        obs_set: str,
        output_dim: int,
        hidden_dims: tuple[int, ...] | list[int] = (32, 32),
        activation: str = "tanh",
        obs_normalization: bool = True,
        distribution_cfg: dict | None = None,
        embedding_group: str = "embedding",
        generator_hidden: tuple[int, ...] | list[int] = (64, 64),
        generator_activation: str = "elu",
    ) -> None:
        _init_inputs(self, obs, obs_groups, obs_set, obs_normalization)
        if embedding_group not in obs.keys():
            raise ValueError(f"HyperModel needs the observation group {embedding_group!r}")
        self.embedding_group = embedding_group
        self.embedding_dim = obs[embedding_group].shape[-1]
        if distribution_cfg is not None:
            dist_class, dist_cfg = resolve_class(distribution_cfg)
            self.distribution = dist_class(output_dim, **dist_cfg)
            mlp_output_dim = self.distribution.input_dim
        else:
            self.distribution = None
            mlp_output_dim = output_dim
        self.mlp = HyperMLP(self.obs_dim, mlp_output_dim, tuple(hidden_dims), activation, self.embedding_dim,
                            tuple(generator_hidden), generator_activation)
        if isinstance(mlp_output_dim, (list, tuple)) and len(mlp_output_dim) == 2:
            # Beta head: zero the β half of the last base layer, as rsl_rl does, for a near-uniform start.
            last = self.mlp.layers[-1]
            with torch.no_grad():
                last.weight[mlp_output_dim[1]:].zero_()
                last.bias[mlp_output_dim[1]:].zero_()

    def forward(self, obs: TensorDict, masks=None, hidden_state=None, stochastic_output: bool = False):
        obs = unpad_trajectories(obs, masks) if masks is not None else obs
        latent = self.get_latent(obs, masks, hidden_state)
        e, index = obs[self.embedding_group], None
        if "embedding_id" in obs.keys():
            # Embeddings held per episode repeat across a minibatch: run the generators once per distinct one,
            # padded (zero rows, never indexed) to a bucket size so that a compiled network sees few shapes.
            ids = obs["embedding_id"].reshape(-1)
            uniq, inverse = torch.unique(ids, return_inverse=True)
            if uniq.numel() < 0.75 * ids.numel():
                e = e.new_zeros(bucket_size(uniq.numel()), e.shape[-1]).index_copy_(0, inverse, e)
                index = inverse
        out = self.mlp(latent, e, index)
        if self.distribution is not None:
            if stochastic_output:
                self.distribution.update(out)
                if torch.is_grad_enabled():
                    # PPO's update calls forward(stochastic_output=True) only to refresh the distribution and
                    # discards the sample; drawing 16k Beta samples per minibatch cost ~5% of an iteration.
                    return self.distribution.mean
                return self.distribution.sample()
            return self.distribution.deterministic_output(out)
        return out

    def to_network(self, activation: str, generator_activation: str, output: str) -> tuple[dict, dict]:
        """Arrays and description of the exported network (``to_network``)."""
        return to_network(self, activation, generator_activation, output)


def to_network(actor, activation: str, generator_activation: str, output: str) -> tuple[dict, dict]:
    """The exported form of an actor (``HyperModel`` or rsl_rl's ``MLPModel``), in the spirit of rsl_rl's
    ``as_onnx``: float32 NumPy arrays named as ``hypergnc.runtime.network.Network`` reads them, and the network
    description (``spec.network``). The observation normalizer is read through its public ``mean``/``std``."""
    import numpy as np

    arrays: dict = {}

    def put(key, t):
        arrays[key] = t.detach().cpu().float().numpy()  # float32, exactly the trained parameters

    info = {"output": output, "activation": activation, "generator_activation": generator_activation}
    if isinstance(actor, HyperModel):
        layers = actor.mlp.layers
        info.update(kind="hyper", num_layers=len(layers), head_scale=float(layers[0].scale))
        for i, layer in enumerate(layers):
            put(f"l{i}.weight", layer.weight)
            put(f"l{i}.bias", layer.bias)
            linears = [m for m in layer.generator.net if isinstance(m, torch.nn.Linear)]
            for j, lin in enumerate(linears):
                put(f"l{i}.gen{j}.weight", lin.weight)
                put(f"l{i}.gen{j}.bias", lin.bias)
            put(f"l{i}.heads.weight", layer.heads.weight)
            put(f"l{i}.heads.bias", layer.heads.bias)
    else:
        linears = [m for m in actor.mlp if isinstance(m, torch.nn.Linear)]
        info.update(kind="mlp", num_layers=len(linears))
        for i, lin in enumerate(linears):
            put(f"l{i}.weight", lin.weight)
            put(f"l{i}.bias", lin.bias)
    norm = actor.obs_normalizer
    obs_dim = arrays["l0.weight"].shape[1]
    if hasattr(norm, "mean") and hasattr(norm, "std"):
        put("norm_mean", norm.mean.reshape(-1))
        put("norm_std", norm.std.reshape(-1))
        arrays["norm_eps"] = np.array(float(norm.eps), dtype=np.float32)
    else:
        arrays["norm_mean"] = np.zeros(obs_dim, dtype=np.float32)
        arrays["norm_std"] = np.ones(obs_dim, dtype=np.float32)
        arrays["norm_eps"] = np.array(0.0, dtype=np.float32)
    return arrays, info


class MultiCriticModel(MLPModel):
    """One critic MLP per task; each sample's value comes from its own task's critic (task_id group, one-hot)."""

    def __init__(
        self,
        obs: TensorDict,
        obs_groups: dict[str, list[str]],
        obs_set: str,
        output_dim: int,
        hidden_dims: tuple[int, ...] | list[int] = (256, 256),
        activation: str = "elu",
        obs_normalization: bool = True,
        distribution_cfg: dict | None = None,
        task_group: str = "task_id",
    ) -> None:
        if distribution_cfg is not None or output_dim != 1:
            raise ValueError("MultiCriticModel is a critic: output_dim 1, no distribution")
        _init_inputs(self, obs, obs_groups, obs_set, obs_normalization)
        self.task_group = task_group
        self.num_tasks = obs[task_group].shape[-1]
        self.distribution = None
        self.critics = nn.ModuleList(MLP(self.obs_dim, 1, tuple(hidden_dims), activation)
                                     for _ in range(self.num_tasks))
        self.mlp = self.critics[0]  # for code that inspects model.mlp

    def forward(self, obs: TensorDict, masks=None, hidden_state=None, stochastic_output: bool = False):
        obs = unpad_trajectories(obs, masks) if masks is not None else obs
        latent = self.get_latent(obs, masks, hidden_state)
        values = torch.cat([c(latent) for c in self.critics], dim=-1)  # (B, num_tasks)
        return (values * obs[self.task_group]).sum(-1, keepdim=True)


# Special functions for arguments x ≥ 1 (the Beta head's α, β = softplus + 1 ≥ 1): shift below 7 with the
# recurrences, then the asymptotic (Stirling / Bernoulli) series, truncated where the next term is < 3e-11 at 7.
# About 3x cheaper than torch's CPU kernels for lgamma and trigamma and 5x for digamma; these three ran on every
# PPO minibatch (16k x 8 samples, with their backward) and were the largest part of the head's cost.
_SHIFT = 7
_HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)


def _shift(x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, list[torch.Tensor]]:
    small = x < _SHIFT
    return small, torch.where(small, x + _SHIFT, x), [x + i for i in range(_SHIFT)]


def lgamma_ge1(x: torch.Tensor) -> torch.Tensor:
    """ln Γ(x) for x ≥ 1 (same values as torch.lgamma to ~1e-11 relative in float64)."""
    small, y, terms = _shift(x)
    r = 1.0 / y
    r2 = r * r
    s = (y - 0.5) * torch.log(y) - y + _HALF_LOG_2PI + r * (
        1.0 / 12 + r2 * (-1.0 / 360 + r2 * (1.0 / 1260 + r2 * (-1.0 / 1680 + r2 / 1188))))
    prod = terms[0]
    for t in terms[1:]:
        prod = prod * t  # below 14^7 where used: no overflow
    return torch.where(small, s - torch.log(prod), s)


def digamma_ge1(x: torch.Tensor) -> torch.Tensor:
    """ψ(x) = d ln Γ(x)/dx for x ≥ 1."""
    small, y, terms = _shift(x)
    r = 1.0 / y
    r2 = r * r
    s = torch.log(y) - 0.5 * r - r2 * (1.0 / 12 - r2 * (1.0 / 120 - r2 * (1.0 / 252 - r2 * (1.0 / 240 - r2 / 132))))
    inv = sum(1.0 / t for t in terms)
    return torch.where(small, s - inv, s)


def trigamma_ge1(x: torch.Tensor) -> torch.Tensor:
    """ψ'(x) for x ≥ 1."""
    small, y, terms = _shift(x)
    r = 1.0 / y
    r2 = r * r
    s = r + 0.5 * r2 + r * r2 * (1.0 / 6 - r2 * (1.0 / 30 - r2 * (1.0 / 42 - r2 * (1.0 / 30 - r2 * 5.0 / 66))))
    inv2 = sum(1.0 / (t * t) for t in terms)
    return torch.where(small, s + inv2, s)


def beta_special(a: torch.Tensor, b: torch.Tensor) -> tuple[torch.Tensor, ...]:
    """(ln B(a, b), ψ(a), ψ(b), ψ(a + b)) for a, b ≥ 1."""
    ab = a + b
    return (lgamma_ge1(a) + lgamma_ge1(b) - lgamma_ge1(ab), digamma_ge1(a), digamma_ge1(b), digamma_ge1(ab))


def beta_trigammas(a: torch.Tensor, b: torch.Tensor) -> tuple[torch.Tensor, ...]:
    return trigamma_ge1(a), trigamma_ge1(b), trigamma_ge1(a + b)


class _BetaSpecial(torch.autograd.Function):
    """(a, b) → ``beta_special(a, b)`` with the analytic backward: d lnB/da = ψ(a) − ψ(a+b), dψ(a)/da = ψ'(a).
    Trigammas are computed only when a ψ output gets a gradient (the entropy). ``fwd`` and ``tri`` are
    ``beta_special`` and ``beta_trigammas`` or their compiled versions (one fused kernel each)."""

    @staticmethod
    def forward(ctx, a, b, fwd, tri):
        lbeta, pa, pb, pab = fwd(a, b)
        ctx.set_materialize_grads(False)
        ctx.tri = tri
        ctx.save_for_backward(a, b, pa, pb, pab)
        return lbeta, pa, pb, pab

    @staticmethod
    def backward(ctx, g_lbeta, g_pa, g_pb, g_pab):
        a, b, pa, pb, pab = ctx.saved_tensors
        if g_lbeta is not None:
            ga, gb = g_lbeta * (pa - pab), g_lbeta * (pb - pab)
        else:
            ga, gb = torch.zeros_like(a), torch.zeros_like(b)
        if g_pa is not None or g_pb is not None or g_pab is not None:
            ta, tb, tab = ctx.tri(a, b)
            if g_pa is not None:
                ga = ga + g_pa * ta
            if g_pb is not None:
                gb = gb + g_pb * tb
            if g_pab is not None:
                ga, gb = ga + g_pab * tab, gb + g_pab * tab
        return ga, gb, None, None


def _same_tensor(x: torch.Tensor, y: torch.Tensor) -> bool:
    """x is y or a full view of it (rsl_rl slices the parameters before the KL)."""
    return x.data_ptr() == y.data_ptr() and x.shape == y.shape and x.stride() == y.stride()


class ClosedFormBeta(BetaDistribution):
    """rsl_rl's Beta head (α, β = softplus + 1, actions rescaled from [0, 1]) with log-probability, entropy and KL
    written in closed form instead of through ``torch.distributions.Beta`` (a two-component Dirichlet that stacks
    and un-stacks its parameters on every call): the same values (tested to 1e-9 in float64 and its gradients
    against torch's special functions). ln B(α, β) and the digammas are computed once per ``update`` and shared by
    the log-probability, the entropy and the KL, with the special functions of ``lgamma_ge1`` & co. These run on
    every PPO minibatch (16k × 8 samples). Sampling is the same Gamma-ratio construction torch uses."""

    _fwd = staticmethod(beta_special)
    _tri = staticmethod(beta_trigammas)

    def set_compile(self, on: bool) -> None:
        """Run the special functions as compiled (fused) kernels: ~4x faster on the CPU than either torch's
        kernels or the same series run op by op."""
        self._fwd = torch.compile(beta_special, dynamic=False) if on else beta_special
        self._tri = torch.compile(beta_trigammas, dynamic=False) if on else beta_trigammas

    def update(self, mlp_output: torch.Tensor) -> None:
        alpha_raw, beta_raw = torch.unbind(mlp_output, dim=-2)
        self._alpha = torch.nn.functional.softplus(alpha_raw) + 1.0
        self._beta = torch.nn.functional.softplus(beta_raw) + 1.0
        self._distribution = None
        self._special = None

    def _special_values(self) -> tuple[torch.Tensor, ...]:
        if self._special is None:
            self._special = _BetaSpecial.apply(self._alpha, self._beta, self._fwd, self._tri)
        return self._special

    def sample(self) -> torch.Tensor:
        ga = torch._standard_gamma(self._alpha)
        gb = torch._standard_gamma(self._beta)
        x = (ga / (ga + gb)).clamp(torch.finfo(ga.dtype).tiny, 1.0 - torch.finfo(ga.dtype).eps)
        return x * self._range_scale + self._range_offset

    @property
    def std(self) -> torch.Tensor:
        a, b = self._alpha, self._beta
        return torch.sqrt(a * b / ((a + b).pow(2) * (a + b + 1.0))) * self._range_scale

    @property
    def entropy(self) -> torch.Tensor:
        a, b = self._alpha, self._beta
        lbeta, pa, pb, pab = self._special_values()
        h = lbeta - (a - 1.0) * pa - (b - 1.0) * pb + (a + b - 2.0) * pab
        return h.sum(dim=-1)

    def log_prob(self, outputs: torch.Tensor) -> torch.Tensor:
        x = ((outputs - self._range_offset) / self._range_scale).clamp(1e-6, 1.0 - 1e-6)
        a, b = self._alpha, self._beta
        lbeta = self._special_values()[0]
        lp = (a - 1.0) * torch.log(x) + (b - 1.0) * torch.log1p(-x) - lbeta
        return (lp - self._log_range_scale).sum(dim=-1)

    def kl_divergence(self, old_params: tuple[torch.Tensor, ...], new_params: tuple[torch.Tensor, ...]) -> torch.Tensor:
        a1, b1 = old_params
        a2, b2 = new_params
        if self._special is not None and _same_tensor(a2, self._alpha) and _same_tensor(b2, self._beta):
            lbeta2 = self._special[0].detach()  # the update's own parameters (PPO's adaptive schedule)
        else:
            lbeta2 = self._fwd(a2, b2)[0]
        lbeta1, pa1, pb1, pab1 = self._fwd(a1, b1)
        kl = lbeta2 - lbeta1 + (a1 - a2) * (pa1 - pab1) + (b1 - b2) * (pb1 - pab1)
        return kl.sum(dim=-1)


def count_parameters(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())
