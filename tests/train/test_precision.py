"""Training precision (bf16 autocast where it is safe), compiled networks and the closed-form Beta head."""

import math

import pytest
import torch
from rsl_rl.modules.distribution import BetaDistribution

from hypergnc.train import precision as prec
from hypergnc.train.config import preset
from hypergnc.train.hypernet import HyperMLP
from hypergnc.train.models import ClosedFormBeta
from hypergnc.train.runner import Runner


def tiny(method="hypergnc", robot="intball2", precision="bf16"):
    cfg = preset(method, robot)
    cfg.env.envs_per_task = 8
    cfg.ppo.num_mini_batches = 2
    cfg.ppo.num_learning_epochs = 1
    cfg.precision = precision
    return cfg


def test_closed_form_beta_matches_torch():
    torch.manual_seed(0)
    out = torch.randn(500, 2, 8, dtype=torch.float64) * 3
    other = out + 0.3 * torch.randn_like(out)
    ref, new, ref2, new2 = (BetaDistribution(8, (0.0, 1.0)), ClosedFormBeta(8, (0.0, 1.0)),
                            BetaDistribution(8, (0.0, 1.0)), ClosedFormBeta(8, (0.0, 1.0)))
    for d, o in ((ref, out), (new, out), (ref2, other), (new2, other)):
        d.update(o)
    acts = ref.sample()
    torch.testing.assert_close(new.log_prob(acts), ref.log_prob(acts), rtol=0, atol=1e-9)
    torch.testing.assert_close(new.entropy, ref.entropy, rtol=0, atol=1e-9)
    torch.testing.assert_close(new.std, ref.std, rtol=0, atol=1e-12)
    torch.testing.assert_close(new.kl_divergence(new.params, new2.params), ref.kl_divergence(ref.params, ref2.params),
                               rtol=0, atol=1e-9)
    # the KL against the head's own current parameters (PPO's schedule) reuses the cached ln B
    torch.testing.assert_close(new2.kl_divergence(new.params, tuple(p[:500] for p in new2.params)),
                               ref.kl_divergence(ref.params, ref2.params), rtol=0, atol=1e-9)
    # samples: inside (0, 1) and with the distribution's mean (n = 20000 per component: 4 sigma ~ 0.01)
    big = ClosedFormBeta(8, (0.0, 1.0))
    big.update(out[:1].expand(20000, 2, 8))
    s = big.sample()
    assert 0.0 < s.min() and s.max() < 1.0
    assert (s.mean(0) - big.mean[0]).abs().max() < 0.012


@pytest.mark.parametrize("compiled", [False, True])
def test_closed_form_beta_gradients_match_torch(compiled):
    """The analytic backward (digamma, trigamma series) against autograd through torch.distributions.Beta."""
    torch.manual_seed(1)
    out = (torch.randn(300, 2, 8, dtype=torch.float64) * 3).requires_grad_()
    out_ref = out.detach().clone().requires_grad_()
    new, ref = ClosedFormBeta(8, (0.0, 1.0)), BetaDistribution(8, (0.0, 1.0))
    new.set_compile(compiled)
    new.update(out)
    ref.update(out_ref)
    acts = ref.sample().detach()
    w = torch.randn(300, dtype=torch.float64)
    for loss_new, loss_ref in (((new.log_prob(acts) * w).sum(), (ref.log_prob(acts) * w).sum()),
                               ((new.entropy * w).sum(), (ref.entropy * w).sum())):
        (g_new,) = torch.autograd.grad(loss_new, out, retain_graph=True)
        (g_ref,) = torch.autograd.grad(loss_ref, out_ref, retain_graph=True)
        torch.testing.assert_close(g_new, g_ref, rtol=1e-8, atol=1e-9)


def test_special_functions_match_torch_from_1_to_1e6():
    from hypergnc.train.models import digamma_ge1, lgamma_ge1, trigamma_ge1

    x = torch.cat([torch.linspace(1.0, 10.0, 4001, dtype=torch.float64),
                   torch.logspace(1.0, 6.0, 2001, dtype=torch.float64)])
    torch.testing.assert_close(lgamma_ge1(x), torch.lgamma(x), rtol=1e-12, atol=1e-11)
    torch.testing.assert_close(digamma_ge1(x), torch.digamma(x), rtol=1e-12, atol=1e-11)
    torch.testing.assert_close(trigamma_ge1(x), torch.polygamma(1, x), rtol=1e-9, atol=1e-11)
    big = torch.tensor([3e7], dtype=torch.float32)  # no overflow in the shift's product for large arguments
    assert torch.isfinite(lgamma_ge1(big)).all() and torch.isfinite(digamma_ge1(big)).all()


def test_precision_names_and_auto(monkeypatch):
    with pytest.raises(ValueError, match="train.precision"):
        prec.resolve_precision("fp16", "cpu")
    monkeypatch.setattr(prec, "native_bf16", lambda device: False)
    assert prec.resolve_precision("auto", "cpu") == "fp32"
    monkeypatch.setattr(prec, "native_bf16", lambda device: True)
    assert prec.resolve_precision("auto", "cpu") == "bf16"
    assert prec.resolve_precision("fp32", "cpu") == "fp32"


@pytest.mark.parametrize("method", ["hypergnc", "mtrl", "multicritic"])
def test_bf16_runs_hidden_layers_in_bf16_and_outputs_in_fp32(method):
    fp32, bf16 = Runner(tiny(method, precision="fp32")), Runner(tiny(method, precision="bf16"))
    assert bf16.precision == "bf16" and fp32.precision == "fp32"
    # the same parameters under the same names (checkpoints and export do not see the precision)
    bf16.alg.actor.load_state_dict(fp32.alg.actor.state_dict())
    bf16.alg.critic.load_state_dict(fp32.alg.critic.state_dict())
    obs = fp32.env.get_observations()
    seen = []
    hooks = [m.register_forward_hook(lambda m, i, o: seen.append(o.dtype))
             for m in bf16.alg.critic.modules() if isinstance(m, torch.nn.Linear)]
    actor_linears = [m for m in bf16.alg.actor.modules() if isinstance(m, torch.nn.Linear)]
    actor_seen = []
    if method != "hypergnc":  # a plain MLP actor whose Beta head ends in an Unflatten after its output layer
        hooks.append(actor_linears[-1].register_forward_hook(lambda m, i, o: actor_seen.append(o.dtype)))
    with torch.no_grad():
        v32, v16 = fp32.alg.critic(obs), bf16.alg.critic(obs)
        a32, a16 = fp32.alg.actor(obs), bf16.alg.actor(obs)
    for h in hooks:
        h.remove()
    assert torch.bfloat16 in seen, "the critic's hidden layers should run in bf16"
    assert seen[-1] == torch.float32, "the value head must run in fp32"
    assert all(d == torch.float32 for d in actor_seen), "the actor's output layer must run in fp32"
    assert v16.dtype == torch.float32 and a16.dtype == torch.float32
    assert not torch.equal(v16, v32), "bf16 made no difference: autocast is not on"
    scale = v32.abs().max() + 1e-3
    assert (v16 - v32).abs().max() < 0.03 * scale  # bf16 has 8 mantissa bits: ~0.4 % per product
    assert (a16 - a32).abs().max() < 0.03


def test_hyper_mixed_forward_keeps_the_output_layer_fp32():
    torch.manual_seed(0)
    net = HyperMLP(12, [2, 4], (16, 16), "tanh", 5, (8, 8))
    x, e = torch.randn(64, 12), torch.rand(64, 5)
    net.set_precision("cpu", True)
    seen = {}
    hooks = [layer.heads.register_forward_hook(lambda m, i, o, k=k: seen.__setitem__(k, o.dtype))
             for k, layer in enumerate(net.layers)]  # the generators' head products
    out = net.mixed_forward(x, e)
    for h in hooks:
        h.remove()
    assert seen == {0: torch.bfloat16, 1: torch.bfloat16, 2: torch.float32}
    torch.testing.assert_close(out, net(x, e), rtol=0, atol=0.05)
    net.set_precision("cpu", False)
    torch.testing.assert_close(net.mixed_forward(x, e), net(x, e), rtol=0, atol=0)


def test_compiled_fp32_hypernet_trains():
    """fp32 (the precision on CPUs without bf16 units) with compiled networks: the compiled forward replaces the
    instance's and must not call itself (it once recursed into its own compiled frame)."""
    cfg = tiny(precision="fp32")
    cfg.compile_models = True
    cfg.env.sim.compile = False
    runner = Runner(cfg)
    assert "fp32, compiled" in runner.describe() and "forward" in vars(runner.alg.actor.mlp)
    obs = runner.env.get_observations()
    actor = runner.alg.actor
    with torch.no_grad():
        latent = actor.get_latent(obs)
        torch.testing.assert_close(actor.mlp(latent, obs["embedding"]),
                                   type(actor.mlp).forward(actor.mlp, latent, obs["embedding"]), rtol=0, atol=1e-5)
    history = runner.learn(1)
    assert all(math.isfinite(v) for v in history[0]["losses"].values())


def test_compiled_networks_match_eager_and_train():
    cfg = tiny(precision="bf16")
    cfg.compile_models = True
    cfg.env.sim.compile = False
    runner = Runner(cfg)
    assert "bf16, compiled" in runner.describe()
    obs = runner.env.get_observations()
    actor, critic = runner.alg.actor, runner.alg.critic
    assert "forward" in vars(actor.mlp) and "forward" in vars(critic.mlp), "networks were not compiled"
    latent = actor.get_latent(obs)
    with torch.no_grad():
        compiled = actor.mlp(latent, obs["embedding"])
        eager = actor.mlp.mixed_forward(latent, obs["embedding"])
    torch.testing.assert_close(compiled, eager, rtol=0, atol=2e-2)
    before = {k: v.clone() for k, v in actor.state_dict().items()}
    history = runner.learn(1)
    assert all(torch.isfinite(v).all() for v in actor.state_dict().values())
    assert any(not torch.equal(v, before[k]) for k, v in actor.state_dict().items())
    assert all(torch.isfinite(torch.tensor(v)) for v in history[0]["losses"].values())
    plain = Runner(tiny(precision="fp32"))
    assert "fp32, not compiled" in plain.describe()
